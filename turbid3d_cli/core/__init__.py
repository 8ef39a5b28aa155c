"""Pure algorithms over numpy arrays: no files, no click."""
