"""Datasets on disk, their loading, splitting and augmentation for training."""
