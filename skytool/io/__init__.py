"""Artefact I/O: EXR/HDR images through OpenImageIO, self-describing NPZ artefacts, previews."""
