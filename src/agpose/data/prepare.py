"""Check a data root before training: ``python -m agpose.data.prepare ROOT [--dataset NAME]``.

Reports what is present and what is missing, with the fix for each, and exits non-zero when something
that the chosen dataset(s) need is missing or broken. Besides the tree of ``docs/nocs-data-format.md`` it
opens a sample of frames (``--frames``, spread over each list) as the readers would: label keys, PNG
decoding, the instance mask and the results-pickle keys. Each dataset's layout does the check
(:meth:`agpose.data.layout.Layout.check_root`: :mod:`agpose.data.nocs_layout`, and ``--dataset housecat6d`` a
HouseCat6D root, :mod:`agpose.data.housecat6d_layout`; a layout of your own brings its own).
``--generate`` writes the synthetic tree (of the chosen layout) first when ROOT does not hold one.
``--build`` first makes the preprocessed NOCS tree from the downloads unpacked in ROOT (the released recipe's
lists, training labels and model pickles: :mod:`agpose.data.build_nocs`), then checks it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agpose.data.datasets import DATASETS
from agpose.data.layout import Report, layout_of
from agpose.data.nocs_layout import NOCSLayout

__all__ = ["check_root", "main"]

#: ``--dataset all``: every item that a dataset of the NOCS layout needs
ALL = "all"


def _nocs_items() -> tuple[str, ...]:
    nocs = [d for d in DATASETS.values() if isinstance(layout_of(d.layout), NOCSLayout)]
    return tuple(dict.fromkeys(item for d in nocs for item in d.prepare_items))


def check_root(root: str | Path, dataset: str = ALL, frames: int = 8) -> Report:
    """Check ``root`` for ``dataset`` (a file of ``conf/data/``, or ``all``: every NOCS item) with its layout's
    check; open ``frames`` sample frames per split."""
    if dataset == ALL:
        return NOCSLayout().check_root(Path(root), ALL, _nocs_items(), frames)
    if dataset not in DATASETS:
        raise ValueError(f"dataset must be one of {sorted(DATASETS) + [ALL]}, got {dataset!r}")
    spec = DATASETS[dataset]
    return layout_of(spec.layout).check_root(Path(root), dataset, spec.prepare_items, frames)


def _generate(a: argparse.Namespace) -> int:
    """``--generate``: the synthetic stand-in of the dataset's layout in ``a.root``."""
    from agpose.data import synthetic

    layout = NOCSLayout() if a.dataset == ALL else layout_of(DATASETS[a.dataset].layout)
    if layout.synthetic is None:
        print(f"error: --generate: no synthetic stand-in writes the layout of dataset {a.dataset}", file=sys.stderr)
        return 2
    print(f"generating synthetic {layout.synthetic} data in {a.root} (if not already there)")
    try:
        synthetic.generate(a.root, n_train=a.n_train, n_test=a.n_test, seed=a.seed, layout=layout.synthetic)
    except (FileExistsError, NotADirectoryError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


def _build(a: argparse.Namespace) -> int | None:
    """``--build``: the preprocessed NOCS tree from the downloads in ``a.root``; an exit code to stop with, or
    None to go on to the check."""
    if a.dataset != ALL and not isinstance(layout_of(DATASETS[a.dataset].layout), NOCSLayout):
        print(f"error: --build makes the NOCS tree; {a.dataset} is read as downloaded", file=sys.stderr)
        return 2
    from agpose.data import build_nocs

    try:
        summary = build_nocs.build(
            a.root, workers=a.workers, shard=None if a.shard is None else build_nocs.parse_shard(a.shard),
            merge=a.merge, test_labels=a.test_labels, mug_frame=a.mug_frame, seed=a.seed,
            progress=not a.no_progress,
        )  # fmt: skip
    except build_nocs.BuildError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if summary is None:  # one shard of several: the merge checks
        return 0
    print(f"({summary.seconds:.1f} s)")
    return None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m agpose.data.prepare", description=__doc__.split("\n")[0])
    p.add_argument("root", help="data root, in the layout of the dataset (NOCS by default)")
    p.add_argument(
        "--dataset", default=ALL, choices=sorted(DATASETS) + [ALL],
        help="what the data must serve: a file of conf/data/ (default: all, every NOCS item)",
    )  # fmt: skip
    p.add_argument("--frames", type=int, default=8, help="sample frames opened per split (0: only the tree)")
    p.add_argument("--generate", action="store_true", help="generate the synthetic tree in ROOT if it has none")
    p.add_argument("--n-train", type=int, default=None, help="with --generate: frames per training split (or scene)")
    p.add_argument("--n-test", type=int, default=None, help="with --generate: frames per test split (or scene)")
    p.add_argument(
        "--seed", type=int, default=0, help="with --generate: the generator's seed; with --build: the seed of the "
        "model sampling and RANSAC draws (default 0)",
    )  # fmt: skip
    b = p.add_argument_group("building from the NOCS downloads (agpose.data.build_nocs)")
    b.add_argument("--build", action="store_true", help="write the lists, labels and model pickles, then check")
    b.add_argument("--workers", type=int, default=None, help="with --build: processes (default: the cores)")
    b.add_argument("--shard", default=None, metavar="K/N", help="with --build: label only the K-th of N shares")
    b.add_argument("--merge", action="store_true", help="with --build: merge finished shards (lists, pickles, report)")
    b.add_argument("--test-labels", action="store_true", help="with --build: label camera/val and real/test too")
    b.add_argument(
        "--mug-frame", choices=("spd", "nocs"), default="spd", help="with --build: 'spd' (default, as released: mug "
        "models shifted onto their body axis, labels not) or 'nocs' (models in the labels' frame)",
    )  # fmt: skip
    b.add_argument("--no-progress", action="store_true", help="with --build: no progress bars")
    a = p.parse_args(argv)
    if a.generate and (generated := _generate(a)):
        return generated
    if a.build and (built := _build(a)) is not None:
        return built
    rep = check_root(a.root, a.dataset, a.frames)
    print(rep.format())
    return 0 if rep.ok else 1


if __name__ == "__main__":
    sys.exit(main())
