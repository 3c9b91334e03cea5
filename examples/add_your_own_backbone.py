"""Add your own backbone: a constant-acceleration baseline, planned through the real Planner.

Demonstrates: the `Backbone` protocol (a `name`, `uses_images`, and `generate(requests)` returning
one `Generation` per request); what the planner puts in each request's `context` (the stage name,
the measured past speeds and curvatures, `n_future`, `dt_s`); answering the stage-1 questions in
words and stage 2 with (speed, curvature) pairs written as text after "Final answer:", which the
real parser reads as it reads a multimodal LLM's answer. On a braking keyframe it beats the
kinematic baseline (constant speed), whose plan drives on past where the car stops.

    python examples/add_your_own_backbone.py --scene scene-0001 --keyframe 13
"""
import tyro

from openemma.backbones import Backbone, Generation, load_backbone
from openemma.data import demo_dataroot, open_dataset
from openemma.metrics import l2_errors
from openemma.planner import Planner


class ConstantAcceleration(Backbone):
    """Keeps the latest change of speed (braking stops at 0 m/s) and the latest curvature."""
    name = "constant-acceleration"
    uses_images = False  # the planner then never decodes an image for it

    def generate(self, requests, cancel=None):  # answers are instant: nothing to cancel
        return [Generation(self.answer(r.context), 0.0, finish_reason="stop") for r in requests]

    def answer(self, ctx) -> str:
        speeds, curvs, dt = list(ctx["past_speed_mps"]), list(ctx["past_curvature_per_m"]), ctx["dt_s"]
        v, k = (speeds[-1], curvs[-1]) if speeds else (0.0, 0.0)
        a = (speeds[-1] - speeds[-2]) / dt if len(speeds) >= 2 else 0.0
        if ctx["stage"] != "trajectory":  # stage 1: no model looks at the image
            return f"Constant acceleration: {v:.2f} m/s, changing by {a:+.2f} m/s^2."
        plan = [(max(0.0, v + a * dt * (i + 1)), k) for i in range(ctx["n_future"])]
        pairs = ", ".join(f"[{s:.2f}, {c:.4f}]" for s, c in plan)
        return f"Speed changes by {a:+.2f} m/s^2 from {v:.2f} m/s.\nFinal answer: [{pairs}]"


def main(scene: str = "scene-0001", keyframe: int = 13) -> None:
    """Plan one keyframe with ConstantAcceleration and with the kinematic baseline; print both L2s."""
    ds = open_dataset(demo_dataroot())
    token = ds.sample_tokens(scene)[keyframe]
    frame, motion = ds.frame(token), ds.ego_motion(token)
    for backbone in (ConstantAcceleration(), load_backbone("kinematic")):
        r = Planner(backbone).plan(frame, motion)
        l2 = l2_errors(r.trajectory_xy, motion.future_xy)
        print(f"{r.backbone}: parse status {r.status}, first pairs {[tuple(p) for p in r.pairs[:3]]}, "
              f"L2 1s {l2['1s']:.2f} m, 2s {l2['2s']:.2f} m, 3s {l2['3s']:.2f} m, avg {l2['avg']:.2f} m")


if __name__ == "__main__":
    tyro.cli(main)
