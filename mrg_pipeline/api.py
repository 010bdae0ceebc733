"""Read a finished run's artefacts from the cache, typed, without running anything.

    from mrg_pipeline.api import Run
    run = Run("runs/2026-12-13/15-00-00")
    registrations = run.load("filter")            # the node's only output, or
    scene = run.load("preprocess", "scene_coarse")  # one port of a node
"""

from __future__ import annotations

import json
from pathlib import Path

from .artefacts import Artefact
from .codecs import read_artefacts


class Run:
    def __init__(self, run_dir: str | Path, cache_dir: str | Path | None = None) -> None:
        self.run_dir = Path(run_dir)
        manifest_path = self.run_dir / "manifest.json"
        if not manifest_path.is_file():
            raise FileNotFoundError(f"{manifest_path} not found: is '{run_dir}' a finished mrg_pipeline run dir?")
        self.manifest = json.loads(manifest_path.read_text())
        recorded = self.manifest.get("cache_dir")
        if cache_dir is None and recorded is None:
            raise ValueError(f"run '{run_dir}' ran with the cache off; pass cache_dir= to look elsewhere")
        self.cache_dir = Path(cache_dir or recorded)
        self.stages = {entry["name"]: entry for entry in self.manifest["stages"]}

    def entry(self, node: str) -> Path:
        if node not in self.stages:
            raise KeyError(f"run has no node '{node}'; nodes: {', '.join(self.stages)}")
        stage = self.stages[node]["stage"].partition("@")[0]
        return self.cache_dir / stage / f"{self.stages[node]['key']}.mcap"

    def load_all(self, node: str) -> dict[str, Artefact]:
        path = self.entry(node)
        if not path.is_file():
            raise FileNotFoundError(f"cache entry {path} of node '{node}' is gone (cache cleared?); re-run to rebuild it")
        return read_artefacts(path)

    def load(self, node: str, port: str | None = None) -> Artefact:
        outputs = self.load_all(node)
        if port is None:
            if len(outputs) != 1:
                raise KeyError(f"node '{node}' has ports {', '.join(outputs)}; name one")
            return next(iter(outputs.values()))
        if port not in outputs:
            raise KeyError(f"node '{node}' has no port '{port}'; ports: {', '.join(outputs)}")
        return outputs[port]
