#!/usr/bin/env python3
"""Executes stackpick's plans in MuJoCo, step by step: do plans hold in another engine?

A development tool beside the cross-labeller (`mujoco_label.py`, whose scene model, settings
and thresholds it shares). Needs `pip install mujoco==4.0.1`.

For every plan line (from `stackpick plan --scenes S.jsonl [--noise M] --out plans.jsonl`):
settle the scene 0.5 s with every box present, then remove the plan's boxes one at a time in
plan order (set-asides and picks alike: the removed box stops colliding), each followed by
2 s. A **collapse** is a step during which a box still on the shelf moves more than 1 cm or
turns more than 2 deg from its pose before the step (as stackpick's own execution). Refused
plans (no steps) are counted, not executed. Only walls MuJoCo holds still with nothing removed
are meant to be measured: pass `--reference mujoco_labels.jsonl` to skip the others.

Output: one JSON line per executed plan on --out, and a summary JSON on stdout:
`{"orders","refused","executed","collapses","set_asides","collapsed":[ids]}`.

usage: mujoco_execute.py --scenes S.jsonl --plans P.jsonl [--reference L.jsonl] --out R.jsonl
"""

import argparse
import json
import os
import sys

import mujoco

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from mujoco_label import (  # noqa: E402
    SETTLE_S,
    SIMULATE_S,
    die,
    holds_still,
    judge,
    map_in_pool,
    mjcf,
    motions,
    poses,
    read_scenes,
    steps,
    write_lines,
)


def remove(model, data, left, box):
    """Box `box` stops colliding and leaves `left`; 2 s simulated: the motion of the rest
    from before the step (largest displacement, largest rotation, boxes beyond the thresholds)."""
    before = poses(model, data, [i for i in left if i != box])
    g = model.geom(f"g{box}").id
    model.geom_contype[g] = 0
    model.geom_conaffinity[g] = 0
    left.remove(box)
    for _ in range(steps(SIMULATE_S)):
        mujoco.mj_step(model, data)
    return judge(motions(before, poses(model, data, left)))


def execute(job):
    scene, plan = job
    model = mujoco.MjModel.from_xml_string(mjcf(scene))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ids = [b["id"] for b in scene["boxes"]]
    for _ in range(steps(SETTLE_S)):
        mujoco.mj_step(model, data)
    left = list(ids)
    out_steps = []
    collapsed_at = None
    for k, step in enumerate(plan["steps"]):
        box = step["box"]
        md, mr, moved = remove(model, data, left, box)
        out_steps.append(
            {"kind": step["kind"], "box": box, "moved": moved, "max_displacement_m": md, "max_rotation_deg": mr}
        )
        if moved:
            collapsed_at = k
            break
    return {"id": scene["id"], "planner": plan.get("planner"), "steps": out_steps, "collapsed_at": collapsed_at}


def read_plans(path):
    plans = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                plan = rec["plan"]
                _ = [(s["kind"], s["box"]) for s in plan["steps"]]
                plans.append((rec["id"], plan))
            except (json.JSONDecodeError, KeyError, TypeError) as e:
                die(f"{path}:{n}: not a plan line ({e!r}); expected {{\"id\",\"plan\":{{\"steps\":[{{\"kind\",\"box\"}}]}}}}")
    return plans


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", required=True)
    ap.add_argument("--plans", required=True)
    ap.add_argument("--reference", help="MuJoCo labels: only walls MuJoCo holds still are executed")
    ap.add_argument("--out", required=True)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = ap.parse_args()
    scenes = {s["id"]: s for s in read_scenes(a.scenes)}
    plans = read_plans(a.plans)
    held = None
    if a.reference:
        with open(a.reference) as f:
            labels = [json.loads(line) for line in f if line.strip()]
        held = {lab["id"] for lab in labels if holds_still(lab)}
    jobs, refused, skipped = [], [], 0
    for sid, plan in plans:
        if sid not in scenes:
            die(f"{a.plans}: plan for scene {sid}, which is not in {a.scenes}")
        if held is not None and sid not in held:
            skipped += 1
            continue
        if plan.get("refused") or not plan["steps"]:
            refused.append(sid)
            continue
        jobs.append((scenes[sid], plan))
    results = map_in_pool(execute, jobs, a.workers, "mujoco")
    write_lines(a.out, results)
    collapsed = [r["id"] for r in results if r["collapsed_at"] is not None]
    set_asides = sum(1 for r in results for s in r["steps"] if s["kind"] == "set_aside")
    orders = len(jobs) + len(refused)
    print(
        json.dumps(
            {
                "orders": orders,
                "skipped_not_held": skipped,
                "refused": len(refused),
                "refused_pct": 100.0 * len(refused) / max(orders, 1),
                "executed": len(results),
                "collapses": len(collapsed),
                "set_asides": set_asides,
                "collapsed": collapsed,
                "refused_ids": refused,
                "engine": f"mujoco {mujoco.__version__}",
            }
        )
    )


if __name__ == "__main__":
    main()
