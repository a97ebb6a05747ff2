"""Datasets: the format, the synthetic generator, readers, import and preview."""
