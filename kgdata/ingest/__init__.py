"""``kgdata ingest``: released datasets read into kgdata runs (:mod:`kgdata.ingest.stage`)."""

STAGE = "ingest"
