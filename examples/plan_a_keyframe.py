"""Plan one keyframe with the OpenEMMA pipeline and score the plan.

Demonstrates: `Planner` with the kinematic backbone (no model, nothing downloaded) and the default
prompt set; the result's stages (the three chain-of-thought answers, then the trajectory answer,
each with its time); the (speed, curvature) pairs parsed from the last one and their status; the
trajectory they integrate to; its L2 against the ground truth in the paper's (ST-P3) convention.
`load_backbone("qwen2-vl-7b")` or any other key of `list_backbones()` plans the same way.

    python examples/plan_a_keyframe.py --scene scene-0002 --keyframe 14
"""
import tyro

from openemma.backbones import load_backbone
from openemma.data import demo_dataroot, open_dataset
from openemma.metrics import l2_errors
from openemma.planner import Planner
from openemma.prompts import PromptSet


def main(scene: str = "scene-0002", keyframe: int = 14) -> None:
    """Plan one keyframe with the kinematic backbone; print each stage, the pairs and the L2."""
    ds = open_dataset(demo_dataroot())
    token = ds.sample_tokens(scene)[keyframe]
    frame, motion = ds.frame(token), ds.ego_motion(token)

    planner = Planner(load_backbone("kinematic"), PromptSet.default(), method="openemma")
    r = planner.plan(frame, motion)
    for name, stage in r.stages.items():
        print(f"[{name}, {1000 * stage.seconds:.2f} ms] {' '.join(stage.output.split())[:160]}")
    print(f"\nparse status: {r.status} ({r.message}); {len(r.pairs)} pairs, {r.retries} retries")
    for i, ((v, k), (x, y)) in enumerate(zip(r.pairs, r.trajectory_xy)):
        print(f"  t = {0.5 * (i + 1):.1f} s: {v:5.2f} m/s, {k:+.4f} 1/m -> x {x:6.2f} m, y {y:+6.2f} m")

    l2 = l2_errors(r.trajectory_xy, motion.future_xy, convention="stp3")
    print("L2 (ST-P3): " + ", ".join(f"{h} {l2[h]:.2f} m" for h in ("1s", "2s", "3s", "avg"))
          + ("  FAILED (> 10 m at 1 s)" if l2["failed"] else ""))


if __name__ == "__main__":
    tyro.cli(main)
