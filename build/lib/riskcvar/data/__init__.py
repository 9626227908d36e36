"""Datasets: generated from the simulator by ``riskcvar.data.generate`` (Hydra entry point),
stored and loaded by ``riskcvar.data.store`` (one checksummed ``.npz`` per sample, a manifest).

Loading needs neither Hydra nor the simulator: ``Dataset(root).manifest`` and
``load_sample(root, row)``."""

from riskcvar.data.store import ChecksumError, Dataset, DatasetError, load_sample

__all__ = ["ChecksumError", "Dataset", "DatasetError", "load_sample"]
