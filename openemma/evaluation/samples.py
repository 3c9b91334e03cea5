"""Which samples an evaluation plans: the scenes of a devkit split, keyframes with enough past and future."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable


from openemma.data import Dataset, DatasetError


def select_scenes(ds: Dataset, split: str | None = None, scenes: Iterable[str] | None = None) -> list[str]:
    """Scene names of an official devkit split, an explicit list, or (neither) every scene of the dataroot."""
    present = [s.name for s in ds.scenes()]
    if scenes:
        scenes = list(scenes)
        missing = [s for s in scenes if s not in present]
        if missing:
            raise DatasetError(f"scenes not in {ds.version}: {missing}")
        return scenes
    if split is None:
        return present
    from nuscenes.utils.splits import create_splits_scenes  # the devkit's package is slow to import
    splits = create_splits_scenes()
    if split not in splits:
        raise DatasetError(f"unknown split {split!r}; the devkit's splits are {sorted(splits)}")
    chosen = [s for s in present if s in set(splits[split])]
    if not chosen:
        raise DatasetError(f"no scene of split {split!r} ({len(splits[split])} scenes) is in {ds.dataroot} "
                           f"({ds.version}); it holds {present[:5]}...")
    return chosen


@dataclass
class Eligibility:
    samples: list[tuple[str, str]]  # (scene_name, sample_token) in scene and time order
    n_keyframes: int
    n_too_short: int  # keyframes without enough past or future


def eligible_samples(ds: Dataset, scene_names: list[str], min_past: int = 10, min_future: int = 10) -> Eligibility:
    """Keyframes with `min_past` keyframes of history and `min_future` of ground truth (the paper's windows)."""
    samples, total = [], 0
    for scene in scene_names:
        tokens = ds.sample_tokens(scene)
        total += len(tokens)
        samples += [(scene, t) for i, t in enumerate(tokens) if i >= min_past and len(tokens) - 1 - i >= min_future]
    return Eligibility(samples, total, total - len(samples))
