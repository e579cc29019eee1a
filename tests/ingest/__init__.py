"""Tests of kgdata ingest."""
