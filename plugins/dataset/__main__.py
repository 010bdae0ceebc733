"""``python -m plugins.dataset``: generate (or reuse) a synthetic dataset and print its root.

    python -m plugins.dataset                                   # 100 scenes, 70/10/20, 2 workers
    python -m plugins.dataset n_scenes=500 splits=[train,val] tiers.hard.max_instances=14
    python -m plugins.dataset --cache-dir runs/cache --root /data/cells scanner.angular_step_deg=0.2
    python -m plugins.dataset --preset unseen_family n_scenes=6    # a named split (plugins/dataset/SPLITS.md)

Every ``key=value`` is a DatasetConfig field (plugins/dataset/synthetic/generate.py), in
OmegaConf dot-list syntax. The root is ``<cache dir>/dataset/<key>/`` unless --root is given.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m plugins.dataset", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache-dir", default="runs/cache", help="cache directory (default: runs/cache)")
    parser.add_argument("--root", default=None, help="write here instead of <cache dir>/dataset/<key>")
    parser.add_argument("--preset", default=None,
                        help="start from a named split of conf/dataset/ (plugins/dataset/SPLITS.md), e.g. unseen_family")
    parser.add_argument("overrides", nargs="*", help="DatasetConfig fields, e.g. n_scenes=20 seed=3")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    from .synthetic.format import read_index
    from .synthetic.generate import as_dataset_config, generate_dataset

    try:
        overrides = OmegaConf.from_dotlist(args.overrides)
        if args.preset:
            from .splits import preset_config

            cfg = preset_config(args.preset, **OmegaConf.to_container(overrides))
        else:
            cfg = as_dataset_config(overrides)
        tick = time.perf_counter()
        root = generate_dataset(cfg, cache_dir=args.cache_dir, root=args.root)
    except (OmegaConfBaseException, ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    seconds = time.perf_counter() - tick
    index = read_index(root)
    counts = {split: len(ids) for split, ids in index["splits"].items()}
    generated = [r["seconds"] for r in index["scenes"]]
    print(f"{sum(counts.values())} scenes {counts} in {root}")
    print(f"{seconds:.1f} s wall this run; {sum(generated) / max(len(generated), 1):.2f} s of one worker per scene")
    print(root)
    return 0


if __name__ == "__main__":
    sys.exit(main())
