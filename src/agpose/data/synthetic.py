"""Synthetic CAMERA25 / REAL275 look-alike: procedural objects, exact ray-cast rendering, NOCS layout.

(``--layout housecat6d`` / ``generate(..., layout="housecat6d")`` writes a HouseCat6D look-alike in that
dataset's layout instead, with the same renderer: :mod:`agpose.data.synthetic_housecat6d`. ``--layout nocs-raw``
writes the same scenes as the NOCS layout in the form of the public NOCS downloads, before any preprocessing
(meshes, ``gts/``, no labels, lists or model pickles; with edge cases the preprocessing must handle):
:mod:`agpose.data.synthetic_raw`. ``--layout bop`` writes its REAL-like scenes in the BOP layout:
:mod:`agpose.data.synthetic_bop`. What follows is the NOCS layout, the default, whose output does not depend on
those options' existence.)

``generate(root, n_train, n_test, seed)`` (or ``python -m agpose.data.synthetic ROOT --n-train N
--n-test M --seed S``) writes, under ``root``, the tree the NOCS readers expect
(``docs: nocs-data-format.md`` sections 1-5)::

    camera/{train,val}/NNNNN/FFFF_{color,depth,mask,coord}.png, FFFF_meta.txt, FFFF_label.pkl
    camera/{train,val}_list_all.txt, camera/{train,val}_list.txt
    camera_full_depths/{train,val}/NNNNN/FFFF_composed.png
    real/train/scene_1..7/FFFF_*, real/test/scene_1..6/FFFF_*
    real/{train,test}_list_all.txt, real/{train,test}_list.txt
    obj_models/{camera_train,camera_val,real_train,real_test}.pkl      (name -> float64 (1024, 3))
    segmentation_results/CAMERA25/results_val_NNNNN_FFFF.pkl
    segmentation_results/REAL275/results_test_scene_K_FFFF.pkl
    .agpose_synthetic.json                                              (marker: arguments, version)

Sizes: ``n_train`` frames in each training split (``camera/train`` and ``real/train``) and ``n_test``
frames in each test split (``camera/val`` and ``real/test``); the defaults give 300 training and 100
test frames in all. Object models: ``n_models_train`` / ``n_models_test`` procedural instances per
category and domain; test splits only use their held-out instances (unseen shapes).

Scenes: 1-5 objects standing on a support plane (random yaw, tilt <= 5 degrees), seen from a random
viewpoint (elevation 15-65 degrees) with the CAMERA intrinsics (``camera``) or the REAL intrinsics
(``real``). CAMERA-like frames are independent scenes with a random metric scale per object and,
with probability ``DISTRACTOR_PROB``, a box-like distractor (class 0 in ``_meta.txt``, an id in the
mask after the category objects, coord 0, no label entry). REAL-like frames share one object layout
per scene folder (only the viewpoint changes) and every REAL instance has a fixed metric size. Rendering ray-casts the analytic shapes at every pixel centre, so the coord
map holds the exact surface point (8-bit quantised) and depth is exact before noise:

* REAL ``_depth.png``: objects and support plane, with depth-dependent Gaussian noise (about 1-2 mm
  at 0.6-1 m), missing pixels at depth discontinuities, at grazing angles and at random, 0 beyond 2.6 m.
* CAMERA ``_depth.png``: the objects only, exact (rounded to mm), background 0; ``_composed.png``:
  the same objects over the noisy support plane (like NOCS' synthetic objects on real depth).
* ``_mask.png``: 8-bit instance ids 1..n in ``_meta.txt`` order, background 255. ``_coord.png``:
  R, G, B = 255 (x + 0.5), 255 (y + 0.5), 255 (0.5 - z). ``_color.png``: per-instance part colours,
  Lambertian plus a little specular shading, textured support plane, sensor noise.

Every instance keeps >= 100 pixels with depth, >= 55 % of its unoccluded silhouette, lies fully inside
the image, and has a box of at most 420 x 580 pixels. Mug handle visibility is 1 when at least
``HANDLE_MIN_PIXELS`` handle pixels survive in the rendering. Labels follow the DPDN variant
(section 3); test-split labels add ``poses`` and ``handle_visibility`` (class_ids then an array).
The result pkls carry GT fields and detections made from the GT masks (mask jitter, misses, class
confusions, false positives, scores), sorted by score. Mugs are *not* re-centred on their body axis
(no SPD ``mug_meta`` shift): models, coord maps and labels share one NOCS frame.

The marker's ``complete`` flag turns true only when the whole tree is written (readers may test it).
Re-running: a folder holding the marker written with the same arguments by a completed run is left
as it is (``generate`` returns at once) unless ``overwrite=True``; a folder with the marker of another
or an unfinished run is cleared (only the paths listed above) and regenerated. A non-empty folder
without the marker is never touched: ``FileExistsError`` names it.

Randomness: every frame draws from its own ``numpy.random.Generator`` seeded with
``SeedSequence(seed, spawn_key=(domain, split, 0, index))`` (REAL scene layouts with
``(domain, split, 1, scene)``, models with ``(9, domain, split, category, i)``), so a frame does not
depend on the others, on ``workers`` or on the order they are made in.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time
from pathlib import Path

from agpose import __version__
from agpose.data import synthetic_bop, synthetic_housecat6d, synthetic_raw
from agpose.data.scenes import (
    GENERATOR_VERSION,
    MARKER,
    ModelInstance,
    check_output_root,
    existing_run,
    same_run,
)
from agpose.data.synthetic_scenes import (
    DOMAINS,
    FrameTask,
    build_models,
    frame_label,
    frame_tasks,
    render_frame,
    save_png,
    segmentation_result,
)

__all__ = [
    "generate",
    "build_models",
    "render_frame",
    "write_frame",
    "frame_tasks",
    "main",
]


LAYOUTS = ("nocs", "nocs-raw", "housecat6d", "bop")


def write_frame(root: Path, task: FrameTask, models: dict[str, list[ModelInstance]], seed: int) -> str:
    """Render and write one frame (and its results pkl for test splits); returns its list line."""
    fr = render_frame(task, models, seed)
    base = root / task.domain / task.rel
    base.parent.mkdir(parents=True, exist_ok=True)
    save_png(base.with_name(base.name + "_color.png"), fr["color"])
    save_png(base.with_name(base.name + "_depth.png"), fr["depth"])
    save_png(base.with_name(base.name + "_mask.png"), fr["mask"])
    save_png(base.with_name(base.name + "_coord.png"), fr["coord"])
    if task.domain == "camera":
        comp = root / "camera_full_depths" / task.rel
        comp.parent.mkdir(parents=True, exist_ok=True)
        save_png(comp.with_name(comp.name + "_composed.png"), fr["composed"])
    with open(base.with_name(base.name + "_meta.txt"), "w") as f:
        for i, c, syn, name in fr["meta"]:
            f.write(f"{i} {c} {syn} {name}\n" if task.domain == "camera" else f"{i} {c} {name}\n")
    test = task.split != "train"
    with open(base.with_name(base.name + "_label.pkl"), "wb") as f:
        pickle.dump(frame_label(fr, test), f, protocol=4)
    if test:
        sub = "CAMERA25" if task.domain == "camera" else "REAL275"
        name = "results_" + task.rel.replace("/", "_") + ".pkl"
        with open(root / "segmentation_results" / sub / name, "wb") as f:
            pickle.dump(segmentation_result(task, fr, seed), f, protocol=4)
    return task.rel


# ------------------------------------------------------------------------------------------------
# The whole tree
# ------------------------------------------------------------------------------------------------
_WORKER: dict = {}


def _init_worker(root: str, models, seed: int) -> None:
    _WORKER.update(root=Path(root), models=models, seed=seed)


def _work(task: FrameTask) -> tuple[FrameTask, str]:
    return task, write_frame(_WORKER["root"], task, _WORKER["models"], _WORKER["seed"])


def _write_models(root: Path, models: dict[str, list[ModelInstance]]) -> dict[str, list[ModelInstance]]:
    (root / "obj_models").mkdir(exist_ok=True)
    for key, insts in models.items():
        with open(root / "obj_models" / f"{key}.pkl", "wb") as f:
            pickle.dump({m.name: m.points for m in insts}, f, protocol=4)
    for sub in ("CAMERA25", "REAL275"):
        (root / "segmentation_results" / sub).mkdir(parents=True, exist_ok=True)
    return models


def generate(
    root: str | os.PathLike,
    n_train: int | None = None,
    n_test: int | None = None,
    seed: int = 0,
    *,
    layout: str = "nocs",
    n_models_train: int | None = None,
    n_models_test: int | None = None,
    workers: int | None = None,
    progress: bool = True,
    overwrite: bool = False,
    **scenes: int | None,
) -> Path:
    """Write a synthetic CAMERA25/REAL275-style tree (``layout="nocs"``), the same scenes as raw NOCS downloads
    (``layout="nocs-raw"``, :mod:`agpose.data.synthetic_raw`; the counts as for ``nocs``, at least
    ``synthetic_raw.MIN_TRAIN`` / ``MIN_TEST`` frames and 2 training models per category), the REAL-like scenes in
    the BOP layout (``layout="bop"``, :mod:`agpose.data.synthetic_bop`; the counts as for ``nocs``) or a
    HouseCat6D-style tree (``layout="housecat6d"``, :mod:`agpose.data.synthetic_housecat6d`) under ``root`` and
    return its path.

    NOCS: ``n_train`` / ``n_test`` (default 150 / 50): frames per training / test split of each domain
    (CAMERA-like and REAL-like), so ``2 n_train`` training and ``2 n_test`` test frames in all;
    ``n_models_*`` (default 5 / 3) instances per category and domain. HouseCat6D: ``n_train`` / ``n_test``
    frames per training / test scene, ``scenes`` the keywords ``n_train_scenes``, ``n_val_scenes``,
    ``n_test_scenes`` (defaults: ``synthetic_housecat6d.DEFAULTS``). ``workers``: processes (default
    ``min(2, cpu_count)``); the output does not depend on it. See the module docstring for the layout and
    for what happens when ``root`` is not empty.
    """
    if layout == "housecat6d":
        counts = dict(n_train=n_train, n_test=n_test, n_models_train=n_models_train, n_models_test=n_models_test)
        return synthetic_housecat6d.generate(
            root, seed, workers=workers, progress=progress, overwrite=overwrite, **counts, **scenes
        )
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {', '.join(map(repr, LAYOUTS))}, got {layout!r}")
    if scenes:
        raise TypeError(f"{sorted(scenes)}: scene counts are arguments of the housecat6d layout only")
    n_train, n_test = (150 if n_train is None else n_train), (50 if n_test is None else n_test)
    n_models_train = 5 if n_models_train is None else n_models_train
    n_models_test = 3 if n_models_test is None else n_models_test
    if layout == "bop":
        return synthetic_bop.generate(
            root, n_train, n_test, seed, n_models_train=n_models_train, n_models_test=n_models_test,
            workers=workers, progress=progress, overwrite=overwrite,
        )  # fmt: skip
    if layout == "nocs-raw":
        return synthetic_raw.generate(
            root, n_train, n_test, seed, n_models_train=n_models_train, n_models_test=n_models_test,
            workers=workers, progress=progress, overwrite=overwrite,
        )  # fmt: skip
    return _generate_nocs(root, n_train, n_test, seed, n_models_train, n_models_test, workers, progress, overwrite)


def _generate_nocs(
    root: str | os.PathLike,
    n_train: int,
    n_test: int,
    seed: int,
    n_models_train: int,
    n_models_test: int,
    workers: int | None,
    progress: bool,
    overwrite: bool,
) -> Path:
    """:func:`generate` for the NOCS layout."""
    if n_train < 1 or n_test < 1:
        raise ValueError(f"n_train and n_test must be >= 1, got {n_train}, {n_test}")
    if n_models_train < 1 or n_models_test < 1:
        raise ValueError("n_models_train and n_models_test must be >= 1")
    root = Path(root)
    args = {
        "n_train": int(n_train),
        "n_test": int(n_test),
        "seed": int(seed),
        "n_models_train": int(n_models_train),
        "n_models_test": int(n_models_test),
    }
    if not check_output_root(root, args, overwrite):
        return root
    root.mkdir(parents=True, exist_ok=True)
    marker = {
        "generator": "agpose.data.synthetic",
        "generator_version": GENERATOR_VERSION,
        "agpose_version": __version__,
        "args": args,
        "complete": False,
    }
    (root / MARKER).write_text(json.dumps(marker, indent=2))
    t0 = time.time()
    tasks = frame_tasks(n_train, n_test)
    workers = min(2, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    done = _write_all_frames(root, tasks, seed, n_models_train, n_models_test, workers, progress)
    _write_lists(root, done)
    marker["complete"] = True
    marker["seconds"] = round(time.time() - t0, 2)
    marker["frames"] = len(tasks)
    (root / MARKER).write_text(json.dumps(marker, indent=2))
    return root


def _write_all_frames(
    root: Path,
    tasks: list[FrameTask],
    seed: int,
    n_models_train: int,
    n_models_test: int,
    workers: int,
    progress: bool,
) -> list[FrameTask]:
    """The models, then every frame of ``tasks`` (in ``workers`` processes); returns the tasks done, as they end."""
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), desc="synthetic frames", unit="frame", disable=not progress)
    done: list[FrameTask] = []
    if workers == 1:
        models = _write_models(root, build_models(seed, n_models_train, n_models_test))
        for task in tasks:
            write_frame(root, task, models, seed)
            done.append(task)
            bar.update()
    else:
        import multiprocessing as mp

        # fork: cheap start, no re-import of __main__ (works from notebooks and stdin scripts)
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        with ctx.Pool(workers) as pool:
            models = _write_models(root, build_models(seed, n_models_train, n_models_test, pool=pool))
        with ctx.Pool(workers, initializer=_init_worker, initargs=(str(root), models, seed)) as pool:
            for task, _ in pool.imap_unordered(_work, tasks, chunksize=2):
                done.append(task)
                bar.update()
    bar.close()
    return done


def _write_lists(root: Path, done: list[FrameTask]) -> None:
    """Each split's ``_list_all.txt`` and ``_list.txt``: its frames, sorted."""
    for domain in DOMAINS:
        for split in ("train", "val") if domain == "camera" else ("train", "test"):
            lines = sorted(t.rel for t in done if t.domain == domain and t.split == split)
            text = "".join(line + "\n" for line in lines)
            (root / domain / f"{split}_list_all.txt").write_text(text)
            (root / domain / f"{split}_list.txt").write_text(text)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m agpose.data.synthetic", description=__doc__.split("\n")[0])
    p.add_argument("root", help="output folder (new, empty, or made by this generator)")
    p.add_argument(
        "--layout",
        choices=LAYOUTS,
        default="nocs",
        help="the tree to write: NOCS (CAMERA25/REAL275, preprocessed), nocs-raw (the same scenes as the raw NOCS "
        "downloads, for testing a preprocessing; at least 12 / 4 frames), HouseCat6D, or bop (the REAL-like scenes in the "
        "BOP layout: your own objects' format) (default nocs)",
    )
    p.add_argument(
        "--n-train", type=int, default=None, help="frames per training split and domain (nocs, default 150) or per "
        "training scene (housecat6d, default 4)",
    )  # fmt: skip
    p.add_argument(
        "--n-test", type=int, default=None, help="frames per test split and domain (nocs, default 50) or per test "
        "and validation scene (housecat6d, default 3)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--n-models-train", type=int, default=None, help="training instances per category (and domain; default 5, "
        "housecat6d 1)",
    )  # fmt: skip
    p.add_argument(
        "--n-models-test", type=int, default=None, help="held-out instances per category (and domain; default 3, "
        "housecat6d 1)",
    )  # fmt: skip
    for split, default in (("train", 3), ("val", 1), ("test", 2)):
        p.add_argument(f"--{split}-scenes", type=int, default=None, help=f"housecat6d: {split} scenes ({default})")
    p.add_argument("--workers", type=int, default=None, help="processes (default: min(2, cpu count))")
    p.add_argument("--overwrite", action="store_true", help="regenerate even if the same run is complete")
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    t0 = time.time()
    counts = {"n_train": a.n_train, "n_test": a.n_test, "n_models_train": a.n_models_train}
    counts["n_models_test"] = a.n_models_test
    scenes = {f"n_{s}_scenes": getattr(a, f"{s}_scenes") for s in ("train", "val", "test")}
    try:
        if a.layout == "housecat6d":
            args = synthetic_housecat6d.generator_arguments(
                a.seed, **{k: v for k, v in {**counts, **scenes}.items() if v is not None}
            )
        else:
            if any(v is not None for v in scenes.values()):
                raise ValueError("--train-scenes, --val-scenes, --test-scenes are options of --layout housecat6d")
            defaults = {"n_train": 150, "n_test": 50, "n_models_train": 5, "n_models_test": 3}
            args = {k: defaults[k] if v is None else v for k, v in counts.items()}
            args = {"n_train": args["n_train"], "n_test": args["n_test"], "seed": a.seed, **args}
            if a.layout == "nocs-raw":
                args = synthetic_raw.generator_arguments(**args)
            elif a.layout == "bop":
                args = {**args, "layout": synthetic_bop.LAYOUT}
            scenes = {}
        if same_run(existing_run(a.root), args) and not a.overwrite:
            print(
                f"{a.root} already holds this synthetic tree (same arguments); nothing to do (--overwrite "
                "regenerates it)"
            )
            return 0
        root = generate(
            a.root, seed=a.seed, layout=a.layout, workers=a.workers, progress=not a.no_progress,
            overwrite=a.overwrite, **counts, **{k: v for k, v in scenes.items() if v is not None},
        )  # fmt: skip
    except (FileExistsError, NotADirectoryError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    what = {"housecat6d": "HouseCat6D", "nocs-raw": "raw NOCS", "bop": "BOP"}.get(a.layout, "NOCS")
    print(f"synthetic {what} data in {root} ({time.time() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
