"""The keys of a ``data`` config that the training DataModule takes, not the dataset: one
``riskcvar/conf/data/*.yaml`` configures both, and ``riskcvar.data.generate.data_config``
refuses any key that is neither (a misspelt one). A light module, so generation need not import the
DataModule (which imports generation); a test holds it to ``CostmapDataModule``'s arguments."""

LOADING_KEYS: tuple[str, ...] = (
    "holdout",
    "batch_size",
    "num_workers",
    "fractions",
    "generate_if_missing",
    "reference_values",
    "split_seed",
    "name",
)
