"""The Lightning DataModule over a generated dataset: splits, loading, the risk reference.

Splits (seeded, per sample, as the paper's):

* ``holdout: null`` -- ``random``: 90 : 5 : 5 train / val / test over all environments;
* ``holdout: LC`` (any id) -- train and validate on the other environments' 90 / 5 parts, ID
  test on their 5 % test part, OOD test on *all* of the held-out environment. The held-out
  environment never reaches train or validation.

Consecutive samples of a traverse are 2 s apart and overlap, so a per-sample random split
leaks neighbours into the test set (the paper's protocol); the OOD holdout does not. Samples
of held-out worlds (``heldout_world`` in the manifest: new world seeds of every family, see
``riskcvar.data.generate.HeldoutWorlds``) never train or validate: they are the ``worlds``
test split, the honest ID test (those of a held-out environment are left out: they have
another number of label draws than its other samples, which form its OOD test).

Batches are dicts of float32 tensors -- features (B, 10, H, W), mask (B, 1, H, W), labels
(B, K, H, W) with NaN where a draw saw nothing, truth / mu / sigma (B, 1, H, W), voxels
(B, C, Hv, Wv) -- plus ``env`` (list of str) and ``sample`` (B,) manifest row numbers. The
training step picks one of the K draws (``riskcvar.training.module``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler
from torch.utils.data import Dataset as TorchDataset

from riskcvar.data.loading import LoadingConfig, holdout_env
from riskcvar.data.store import Dataset, DatasetError
from riskcvar.evaluate import RiskReference

#: (name in the sample file, name in the batch, whether an (H, W) map gets a channel axis)
ARRAYS = (("features", "features", False), ("known", "mask", True), ("labels", "labels", False),
          ("truth", "truth", True), ("mu", "mu", True), ("sigma", "sigma", True),
          ("voxels", "voxels", False), ("components", "components", False))  # fmt: skip


class SampleSet(TorchDataset):
    """Samples of a dataset by manifest row number, as float32 tensors."""

    def __init__(self, data: Dataset, rows: np.ndarray) -> None:
        self.data, self.rows = data, np.asarray(rows, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, Any]:
        row = int(self.rows[i])
        arrays = self.data[row]
        out: dict[str, Any] = {}
        for name, key, add_channel in ARRAYS:
            if name in arrays:
                a = torch.from_numpy(np.array(arrays[name], dtype=np.float32))  # a copy
                out[key] = a[None] if add_channel else a
        out["env"] = str(self.data.manifest["environment"].iloc[row])
        out["sample"] = row
        return out


class EpochSampler(Sampler[int]):
    """A permutation seeded by (seed, epoch): the same order after a resume from a checkpoint
    (Lightning calls ``set_epoch`` on samplers that have it)."""

    def __init__(self, n: int, seed: int) -> None:
        self.n, self.seed, self.epoch = n, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        g = torch.Generator().manual_seed(self.seed * 7919 + self.epoch)
        return iter(torch.randperm(self.n, generator=g).tolist())


def split_rows(
    environments: np.ndarray,
    holdout: str | None,
    seed: int,
    fractions: tuple[float, float, float] = (0.9, 0.05, 0.05),
    heldout_world: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Manifest row numbers of train / val / test_id (/ test_worlds with held-out worlds,
    / test_ood with a holdout)."""
    if not np.isclose(sum(fractions), 1.0) or min(fractions) < 0:
        raise ValueError(f"split fractions must be >= 0 and sum to 1, got {fractions}")
    envs = np.asarray(environments).astype(str)
    if holdout is not None and holdout not in set(envs):
        raise ValueError(f"holdout {holdout!r} is not in the dataset's environments "
                         f"{sorted(set(envs))}")  # fmt: skip
    rng = np.random.default_rng(seed)
    held = np.zeros(len(envs), bool) if heldout_world is None else np.asarray(heldout_world, bool)
    pool = np.flatnonzero((envs != holdout) & ~held)
    pool = rng.permutation(pool)
    n_val = max(1, round(fractions[1] * len(pool))) if len(pool) > 2 else 0
    n_test = max(1, round(fractions[2] * len(pool))) if len(pool) > 2 else 0
    out = {"val": np.sort(pool[:n_val]), "test_id": np.sort(pool[n_val : n_val + n_test]),
           "train": np.sort(pool[n_val + n_test :])}  # fmt: skip
    if held.any():
        out["test_worlds"] = np.flatnonzero(held & (envs != holdout))
    if holdout:
        out["test_ood"] = np.flatnonzero((envs == holdout) & ~held)
    return out


def _collate(items: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in items[0]:
        values = [it[key] for it in items]
        if isinstance(values[0], torch.Tensor):
            out[key] = torch.stack(values)
        elif key == "sample":
            out[key] = torch.tensor(values)
        else:
            out[key] = values
    return out


#: the loading defaults (one place: ``riskcvar.data.loading.LoadingConfig``)
_LOADING = LoadingConfig()


class CostmapDataModule(L.LightningDataModule):
    """Loads (and first generates, when missing) the dataset a ``data`` config describes.

    Its arguments are the data config's loading keys; every other key (``root``, ``grid``,
    ``environments``, ``sim``, ``mapping``, ...) is the generation config
    (``riskcvar.data.generate.DataConfig``), so one ``conf/data/*.yaml`` builds both.
    """

    def __init__(
        self,
        holdout: str | None = _LOADING.holdout,
        batch_size: int = _LOADING.batch_size,
        num_workers: int = _LOADING.num_workers,
        fractions: tuple[float, float, float] = tuple(_LOADING.fractions),
        generate_if_missing: bool = _LOADING.generate_if_missing,
        reference_values: int = _LOADING.reference_values,
        cache_mb: int = _LOADING.cache_mb,
        split_seed: int = 0,
        name: str | None = _LOADING.name,
        **generation: Any,
    ) -> None:
        super().__init__()
        self.generation = dict(generation)
        self.root = Path(self.generation.get("root", "data/small"))
        self.holdout = holdout_env(holdout)
        self.batch_size, self.num_workers = int(batch_size), int(num_workers)
        self.fractions = tuple(float(f) for f in fractions)
        self.generate_if_missing = generate_if_missing
        self.reference_values = int(reference_values)
        self.cache_bytes = int(cache_mb) << 20
        self.seed, self.name = int(split_seed), name
        self._check_config()
        self.data: Dataset | None = None
        self.rows: dict[str, np.ndarray] = {}
        self._reference: dict[tuple[float, ...], RiskReference] = {}

    #: test split name -> ``split_rows`` key, in the order the test loaders come
    TEST_SPLITS: ClassVar[dict[str, str]] = {
        "id": "test_id",
        "worlds": "test_worlds",
        "ood": "test_ood",
    }

    def _check_config(self) -> None:
        """Loading options checked here, before ``prepare_data`` may spend minutes generating."""
        if self.batch_size < 1 or self.num_workers < 0:
            raise ValueError(f"data.batch_size must be >= 1 and data.num_workers >= 0, got "
                             f"{self.batch_size} and {self.num_workers}")  # fmt: skip
        split_rows(np.array(["a"] * 20), None, 0, self.fractions)  # checks the fractions
        envs = self.generation.get("environments")
        listed = [e for e in envs if not isinstance(envs, dict) or envs[e]] if envs else None
        if self.holdout is not None and listed is not None and self.holdout not in listed:
            raise ValueError(f"data.holdout={self.holdout!r} is not among the data's "
                             f"environments {listed}")  # fmt: skip

    @property
    def test_split_names(self) -> list[str]:
        self.setup()
        return [s for s, key in self.TEST_SPLITS.items() if len(self.rows.get(key, ()))]

    def prepare_data(self) -> None:
        try:
            Dataset(self.root, verify=False)
        except DatasetError:
            if not self.generate_if_missing:
                raise
            from riskcvar.data.generate import generate

            print(f"dataset {self.root} missing: generating it first")
            generate(self.generation)

    def setup(self, stage: str | None = None) -> None:
        if self.data is not None:
            return
        self.data = Dataset(self.root, verify=True, cache_bytes=self.cache_bytes)
        bad = self.data.check()
        if bad:
            raise DatasetError(f"{len(bad)} sample file(s) of {self.root} fail their checksum, "
                               f"e.g. {bad[0]}: regenerate them")  # fmt: skip
        self.data.verify = False  # checked once above; no hashing per training step
        manifest = self.data.manifest
        held = manifest["heldout_world"].to_numpy(bool) if "heldout_world" in manifest else None
        self.rows = split_rows(manifest["environment"].to_numpy(), self.holdout, self.seed,
                               self.fractions, held)  # fmt: skip
        self._check_split(stage)

    def _check_split(self, stage: str | None) -> None:
        """Refuse, at start and with the counts, a split that leaves a stage nothing to do: a
        fit needs training and validation samples, and a test split after it; a test, one."""
        n = {k: len(v) for k, v in self.rows.items()}
        tests = sum(n.get(key, 0) for key in self.TEST_SPLITS.values())
        short = [what for what, need in (("training", n["train"]), ("validation", n["val"]),
                                         ("test", tests)) if not need]  # fmt: skip
        if stage == "test":
            short = [w for w in short if w == "test"]
        if short:
            total = len(self.data.manifest)
            raise DatasetError(
                f"{self.root}: its {total} samples give {n['train']} training, {n['val']} "
                f"validation and {tests} test samples (data.fractions {list(self.fractions)}"
                f"{f', data.holdout {self.holdout}' if self.holdout else ''}): no "
                f"{' and no '.join(short)} samples. A run needs at least 3 samples outside the "
                "held-out ones: import a longer bag (or a shorter --period), or generate more"
            )

    def _loader(self, rows: np.ndarray, train: bool = False) -> DataLoader:
        data = SampleSet(self.data, rows)
        sampler = EpochSampler(len(data), self.seed) if train else None
        return DataLoader(data, batch_size=self.batch_size, sampler=sampler,
                          num_workers=self.num_workers, collate_fn=_collate,
                          persistent_workers=self.num_workers > 0, drop_last=False)  # fmt: skip

    def train_dataloader(self) -> DataLoader:
        return self._loader(self.rows["train"], train=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.rows["val"])

    def test_dataloader(self) -> list[DataLoader]:
        return [self._loader(self.rows[self.TEST_SPLITS[s]]) for s in self.test_split_names]

    def risk_reference(self, alphas: tuple[float, ...]) -> RiskReference:
        """The constant alpha-VaR / alpha-CVaR of the training labels (all draws, known
        cells, pooled: every value weighs the same, a sample with more known cells more):
        the pseudo-R2 reference, computed once per set of alphas."""
        key = tuple(alphas)
        if key not in self._reference:
            self.setup()
            train = self.rows["train"]
            manifest = self.data.manifest
            frac = 1.0
            if "known" in manifest.columns:  # known share per sample: subsample every value alike
                first = self.data[int(train[0])]
                per_known = np.asarray(first["labels"]).shape[0] * first["known"].size
                total = float(manifest["known"].iloc[train].sum()) * per_known
                frac = min(1.0, self.reference_values / max(total, 1.0))
            rng = np.random.default_rng(self.seed)
            values = []
            for row in train:
                s = self.data[int(row)]
                v = np.asarray(s["labels"], np.float32)[:, np.asarray(s["known"]) > 0.5].ravel()
                v = v[np.isfinite(v)]
                values.append(v[rng.random(v.size) < frac] if frac < 1.0 else v)
            self._reference[key] = RiskReference.from_labels(np.concatenate(values), None, key)
        return self._reference[key]
