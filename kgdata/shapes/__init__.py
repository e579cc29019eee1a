"""Procedural category shapes and the canonical orientation templates built from them: what
``normalize --orient auto`` matches meshes against, and what the samples and tests are made of."""
