"""``kgdata ingest``: released datasets read into kgdata runs (:mod:`kgdata.ingest.stage`)."""

from kgdata.stages import INGEST_NOCS

STAGE = INGEST_NOCS.name
