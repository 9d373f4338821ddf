"""Typed records of the dataset's metadata files, shared by every stage (each stage reads them here, not
through another stage's modules)."""
