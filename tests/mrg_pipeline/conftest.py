"""Engine fixtures: tiny stages in a private registry, to test the engine without the real plugins."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from mrg_pipeline.artefacts import Correspondences, PointCloud, Registrations
from mrg_pipeline.registry import Registry, non_key, stage

TOY = Registry()
CALLS: list[str] = []


@dataclass
class MakeConfig:
    count: int = 5
    workers: int = non_key(1)


@stage("toy_make", version="1", inputs={}, outputs={"cloud": PointCloud}, config=MakeConfig, registry=TOY)
def toy_make(config: MakeConfig) -> dict:
    CALLS.append("toy_make")
    points = np.arange(config.count * 3, dtype=np.float32).reshape(-1, 3)
    return {"cloud": PointCloud(points, labels=np.arange(config.count))}


@dataclass
class ShiftConfig:
    offset: float = 1.0


@stage("toy_shift", version="1", inputs={"cloud": PointCloud}, outputs={"cloud": PointCloud},
       config=ShiftConfig, registry=TOY)
def toy_shift(config: ShiftConfig, cloud: PointCloud) -> dict:
    CALLS.append("toy_shift")
    return {"cloud": PointCloud(cloud.points + config.offset, labels=cloud.labels)}


@dataclass
class PoseConfig:
    scale: float = 1.0


@stage("toy_pose", version="1", inputs={"cloud": PointCloud}, outputs={"registrations": Registrations},
       config=PoseConfig, registry=TOY)
def toy_pose(config: PoseConfig, cloud: PointCloud) -> dict:
    CALLS.append("toy_pose")
    transform = np.eye(4)
    transform[:3, 3] = cloud.points.mean(axis=0) * config.scale
    return {"registrations": Registrations(transform[None], [1.0], [1.0], [0.0], [len(cloud)])}


@dataclass
class MatchConfig:
    pass


@stage("toy_match", version="1", inputs={"model": PointCloud, "scene": PointCloud},
       outputs={"correspondences": Correspondences}, config=MatchConfig, registry=TOY)
def toy_match(config: MatchConfig, model: PointCloud, scene: PointCloud) -> dict:
    CALLS.append("toy_match")
    n = min(len(model), len(scene))
    return {"correspondences": Correspondences(np.arange(n), np.arange(n), np.ones(n))}


@dataclass
class GatherConfig:
    pass


@stage("toy_gather", version="1", inputs={"registrations": Registrations}, outputs={"registrations": Registrations},
       config=GatherConfig, fan_in=("registrations",), registry=TOY)
def toy_gather(config: GatherConfig, registrations: list[Registrations]) -> dict:
    CALLS.append("toy_gather")
    return {"registrations": Registrations.concatenate(registrations)}


def chain(offset: float = 1.0, scale: float = 1.0) -> dict:
    """make -> shift -> pose, as a plain config dict."""
    return {
        "make": {"stage": "toy_make", "count": 5},
        "shift": {"stage": "toy_shift", "inputs": {"cloud": "make.cloud"}, "offset": offset},
        "pose": {"stage": "toy_pose", "inputs": {"cloud": "shift.cloud"}, "scale": scale},
    }


class ToyStages:
    registry = TOY
    calls = CALLS
    chain = staticmethod(chain)


@pytest.fixture
def toy():
    CALLS.clear()
    return ToyStages
