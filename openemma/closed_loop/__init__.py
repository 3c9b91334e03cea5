"""Closed loop on the demo world: the planner drives, the scripted world renders what it sees next.

runner (the loop, RolloutSpec, run_rollout), sensors (a Frame at any ego pose), ego_model (executing a plan's
first 0.5 s), traffic (log replay or reactive road users), scores (per rollout, summary rows), rollout_file
(rollouts.jsonl, resumable), oracle (the logged future as a planner), replay (a rollout read back as keyframe
views, and its video). docs/closed-loop.md describes them.
"""
