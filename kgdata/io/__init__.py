"""Readers and writers of every on-disk format kgdata produces or consumes."""
