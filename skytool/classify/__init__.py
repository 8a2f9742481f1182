"""Per-pixel cloud classification of whole-sky images: features, representative vectors, labels."""
