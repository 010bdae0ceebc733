"""A result page (benchmark.md, compare.md) names its dataset as a clone finds it: by the command's
settings, never by where it lies on the machine that ran it."""

from plugins.benchmark.benchmark import dataset_line

KEY = "38c32a061b680f07ef1f5f7d0c77f3bbb44c30dd8f6d4eebc3143af81320ebc3"


def test_a_synthetic_split_is_named_by_its_key_under_the_configured_cache_dir():
    dataset = {"source": "synthetic", "root": f"/home/someone/clone/runs/cache/dataset/{KEY}", "key": KEY,
               "split": "test"}
    assert dataset_line(dataset, "runs/cache") == f"dataset: `runs/cache/dataset/{KEY}`"
    assert "/home/someone" not in dataset_line(dataset, "runs/cache")


def test_scan2cad_pairs_are_named_by_the_setting_of_their_folder():
    dataset = {"source": "scan2cad", "root": "/data/scan2cad_hard", "split": "test"}
    line = dataset_line(dataset, "runs/cache")
    assert "benchmark.scan2cad.root" in line and "/data" not in line


def test_the_pages_shipped_in_docs_carry_no_absolute_path_of_the_machine_that_ran_them():
    import re
    from pathlib import Path

    docs = Path(__file__).resolve().parents[3] / "docs"
    absolute = re.compile(r"(?<![\w.])/(?:work|tmp|home|root|mnt|srv)/")
    offending = [f"{path.relative_to(docs)}:{number}"
                 for path in sorted(docs.rglob("*")) if path.suffix in {".md", ".json", ".csv", ".txt"}
                 for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
                 if absolute.search(line)]
    assert offending == []
