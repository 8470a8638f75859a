#!/usr/bin/env python3
"""Can an order be decided from faces seen within the noise? Asked of MuJoCo, per order.

A development tool beside the cross-labeller and `mujoco_execute.py` (whose scene model,
settings and thresholds it shares). Needs `pip install mujoco==4.0.1`.

For every order picked from --plans (by default the refused ones, and those listed by
`--collapsed R.jsonl`, the output of `mujoco_execute.py`), the true wall is varied
--variants times: the left and right edges of every box near graph G's plan (its boxes, those
touching them and those touching these: `--vary near`, the default; `--vary all`: every box)
move inwards by up to --noise (drawn uniformly, seeded by --seed and the scene id; the heights
and every box's bottom stay, so nothing floats and nothing overlaps; boxes far from the plan
keep their true faces, so their own fine balances do not hide what the plan does). Each
variant is within the noise of the true wall on every edge, so the faces of the true wall,
seen exactly, are a possible sight of either. A
variant MuJoCo holds still with nothing removed (settle 0.5 s and 2 s more, every box
within 5 mm and 1 deg: the cross-labeller's rule) could be the wall the camera saw. On each
such variant, graph G's plan (--graph-g: every box resting on the target, directly or
through others, set aside top-down, then the target: the most a planner sets aside) is
executed as `mujoco_execute.py` does (2 s after each removal; a box still on the shelf
beyond 1 cm / 2 deg is a collapse).

An order is **undecidable at this noise** when graph G's plan holds on the true wall and
collapses on a standing variant: the same sight fits a wall where it holds and a wall where
it does not, so a planner that sees within the noise either refuses it or risks a collapse.
This is a lower bound of sorts: other variants (heights, shifts, widening into gaps) are not
drawn, so an order called decidable here may not be.

`--vary twin --walls W.jsonl --sight S.jsonl` takes instead the walls the planner's twin
rehearses on (`stackpick plan --noise N --seen-out W --seen-variants K [--variant-draw sight]
--sight-out S`: the first --variants of each scene's `<id>~v<k>` walls) and keeps only those
within the noise of the sight on every edge of every box (`within_sight`; an edge the rebuild
clipped to the shelf's side is excused): walls the camera could have seen as it did, heights,
shifts and widening included. Such a wall stands when the boxes near the plan stay within the
still rule (as the twin judges its walls). Since the true wall is also within the noise of the
sight, an order whose plan holds on the truth and collapses on one of them cannot be told
apart from a collapse by any planner that sees within the noise and plans so.

`--wider` executes the plan cleared wider, as a person would: also every box beside one it
removes (no lower than the lowest target) and everything resting on those, top-down.

Output: one JSON line per order on --out; a summary JSON on stdout:
`{"orders","undecidable","holds_on_every_variant","no_standing_variant","fails_on_truth",
"truth_not_held","outside_sight","own_plans","variants","noise_m","vary","undecidable_ids"}`
(the five counts before `outside_sight` add up to the orders; `outside_sight`: twin walls left
out, not within the noise of the sight; `truth_not_held`: the true wall itself does not stand
still in MuJoCo, so nothing is judged). With `--own`, the planner's own plan is executed where it made one
(graph G's where it refused), and "undecidable" means of that plan: taken on a sight that also
fits a wall where it collapses.

usage: mujoco_decidable.py --scenes S.jsonl --plans P.jsonl --graph-g G.jsonl
                           [--collapsed R.jsonl] [--all] [--own] [--noise 0.01] [--variants 16]
                           [--seed 1] [--vary near|all|twin --walls W --sight S] [--wider]
                           --out D.jsonl [--workers 2]
"""

import argparse
import copy
import json
import os
import random
import sys
import zlib

import mujoco

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from mujoco_execute import read_plans, remove  # noqa: E402
from mujoco_label import (  # noqa: E402
    STILL_DEG,
    STILL_M,
    die,
    map_in_pool,
    motions,
    read_scenes,
    settled,
    write_lines,
)


TOUCH_M = 0.005


def touching(a, b):
    """Faces within TOUCH_M along one axis, overlapping along the other."""
    gx = max(a["x"], b["x"]) - min(a["x"] + a["w"], b["x"] + b["w"])
    gy = max(a["y"], b["y"]) - min(a["y"] + a["h"], b["y"] + b["h"])
    return (gx <= TOUCH_M and gy < 0) or (gy <= TOUCH_M and gx < 0)


def near_plan(scene, plan):
    """The plan's boxes and every box touching one of them, and every box touching those."""
    by_id = {b["id"]: b for b in scene["boxes"]}
    near = {st["box"] for st in plan["steps"]}
    for _ in range(2):
        near |= {b["id"] for b in scene["boxes"] if any(touching(b, by_id[n]) for n in near)}
    return near


def widen(scene, plan):
    """The plan cleared wider, as a person would: its boxes, every box beside one of them
    (faces within TOUCH_M sideways, sharing height) no lower than the lowest target, and
    everything resting on those, directly or not; all top-down, up to the last target."""
    by_id = {b["id"]: b for b in scene["boxes"]}
    targets = {st["box"] for st in plan["steps"] if st["kind"] == "pick"}
    low = min(by_id[t]["y"] for t in targets)

    def beside(a, b):
        gx = max(a["x"], b["x"]) - min(a["x"] + a["w"], b["x"] + b["w"])
        gy = max(a["y"], b["y"]) - min(a["y"] + a["h"], b["y"] + b["h"])
        return gx <= TOUCH_M and gy < 0

    def on(a, b):
        """a rests on b."""
        ox = min(a["x"] + a["w"], b["x"] + b["w"]) - max(a["x"], b["x"])
        return ox > 0 and abs(a["y"] - (b["y"] + b["h"])) <= TOUCH_M

    take = {st["box"] for st in plan["steps"]}
    take |= {
        b["id"]
        for b in scene["boxes"]
        if b["y"] >= low - 0.01 and any(beside(b, by_id[t]) for t in take)
    }
    grew = True
    while grew:
        more = {b["id"] for b in scene["boxes"] if b["id"] not in take and any(on(b, by_id[t]) for t in take)}
        take |= more
        grew = bool(more)
    order = sorted(take, key=lambda i: (-by_id[i]["y"], by_id[i]["x"], i))
    last = max(order.index(t) for t in targets)
    steps = [{"box": i, "kind": "pick" if i in targets else "set_aside"} for i in order[: last + 1]]
    return {**plan, "steps": steps}


def variant(scene, noise, rng, only=None):
    v = copy.deepcopy(scene)
    for b in v["boxes"]:
        if only is not None and b["id"] not in only:
            continue
        left = rng.uniform(0.0, noise)
        right = rng.uniform(0.0, noise)
        # Keep at least 1 cm of every box.
        take = min(left + right, max(b["w"] - 0.01, 0.0))
        if left + right > 0:
            left, right = left * take / (left + right), right * take / (left + right)
        b["x"] += left
        b["w"] -= left + right
        b.pop("mass", None)
    return v


def within_sight(wall, sight, noise):
    """Every edge of every box within the noise of the face seen (1 um of rounding allowed);
    an edge the rebuild clipped to the shelf's side (4 mm inside it) is excused: the shelf is
    known."""
    width = wall["shelf"]["width"]
    for b in wall["boxes"]:
        f = sight[b["id"]]
        for got, seen, clip in (
            (b["x"], f["x"], b["x"] <= 0.004 + 1e-9 and f["x"] < b["x"]),
            (b["x"] + b["w"], f["x"] + f["w"], b["x"] + b["w"] >= width - 0.004 - 1e-9 and f["x"] + f["w"] > b["x"] + b["w"]),
            (b["y"], f["y"], False),
            (b["y"] + b["h"], f["y"] + f["h"], False),
        ):
            if abs(got - seen) > noise + 1e-6 and not clip:
                return False
    return True


def run(scene, plan, only=None):
    """(stands, collapsed_at): MuJoCo's still rule with nothing removed (over the boxes in
    `only`, if given), then the plan."""
    model, data, ids, spawn, at_rest, still = settled(scene)
    ms = [
        m
        for part in (motions(spawn, at_rest), motions(at_rest, still))
        for i, m in part.items()
        if only is None or i in only
    ]
    if any(d >= STILL_M or r >= STILL_DEG for d, r in ms):
        return False, None
    left = list(ids)
    for k, step in enumerate(plan["steps"]):
        if remove(model, data, left, step["box"])[2]:
            return True, k
    return True, None


def examine(job):
    scene, plan, source, noise, count, seed, vary, walls, sight, wider = job
    if wider:
        plan = widen(scene, plan)
        source += "-wider"
    truth_stands, truth_at = run(scene, plan)
    rng = random.Random(seed * 1_000_003 + zlib.crc32(scene["id"].encode()))
    only = near_plan(scene, plan) if vary == "near" else None
    standing, collapsed, outside = 0, 0, 0
    if vary == "twin":
        drawn = walls[:count]
    else:
        drawn = (variant(scene, noise, rng, only) for _ in range(count))
    for v in drawn:
        if vary == "twin" and not within_sight(v, sight, noise):
            outside += 1
            continue
        # The twin's walls vary every box: only those near the plan must stand (its rule).
        stands, at = run(v, plan, near_plan(v, plan) if vary == "twin" else None)
        if stands:
            standing += 1
            collapsed += at is not None
    holds = truth_stands and truth_at is None
    extra = {"outside_sight": outside} if vary == "twin" else {}
    return {
        "id": scene["id"],
        "plan": source,
        "set_asides": sum(st["kind"] == "set_aside" for st in plan["steps"]),
        "truth_stands": truth_stands,
        "holds_on_truth": holds,
        "variants": count,
        "standing": standing,
        "collapsed_on": collapsed,
        "undecidable": holds and collapsed > 0,
        **extra,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", required=True)
    ap.add_argument("--plans", required=True, help="the planner's plans (its refusals are examined)")
    ap.add_argument("--graph-g", required=True, help="graph G's plans of the true walls")
    ap.add_argument("--collapsed", help="mujoco_execute.py output: its collapses are examined too")
    ap.add_argument("--all", action="store_true", help="examine every order of --plans")
    ap.add_argument(
        "--own",
        action="store_true",
        help="execute the planner's own plan where it made one (graph G's where it refused)",
    )
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--variants", type=int, default=16)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--vary",
        choices=("near", "all", "twin"),
        default="near",
        help="vary only the plan's boxes and those touching them, two rings deep (near), or every "
        "box (all); or take the walls the planner's twin drew (twin: --walls, --sight)",
    )
    ap.add_argument(
        "--wider",
        action="store_true",
        help="execute the plan cleared wider: also every box beside one it removes (no lower "
        "than the target) and what rests on those",
    )
    ap.add_argument("--walls", help="with --vary twin: `stackpick plan --seen-out W --seen-variants N`")
    ap.add_argument("--sight", help="with --vary twin: `stackpick plan --sight-out S`")
    ap.add_argument("--out", required=True)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = ap.parse_args()
    if not (0.0 < a.noise <= 0.1):
        die(f"--noise must be within (0, 0.1] m, got {a.noise}")
    if a.variants < 1:
        die(f"--variants must be at least 1, got {a.variants}")
    if (a.vary == "twin") != bool(a.walls and a.sight):
        die("--vary twin needs --walls and --sight, and they are used only with it")
    walls, sights = {}, {}
    if a.vary == "twin":
        for w in read_scenes(a.walls):
            base, _, k = w["id"].partition("~v")
            if k:
                walls.setdefault(base, []).append(w)
        with open(a.sight) as f:
            for n, line in enumerate(f, 1):
                try:
                    r = json.loads(line)
                    sights[r["id"]] = {x["id"]: x for x in r["faces"]}
                except (json.JSONDecodeError, KeyError, TypeError) as e:
                    die(f"{a.sight}:{n}: not a `plan --sight-out` line ({e!r})")
    scenes = {s["id"]: s for s in read_scenes(a.scenes)}
    graph_g = dict(read_plans(a.graph_g))
    picked = []
    own = {}
    for sid, plan in read_plans(a.plans):
        if a.all or plan.get("refused") or not plan["steps"]:
            picked.append(sid)
        if a.own and not plan.get("refused") and plan["steps"]:
            own[sid] = plan
    if a.collapsed:
        with open(a.collapsed) as f:
            for n, line in enumerate(f, 1):
                if not line.strip():
                    continue
                try:
                    r = json.loads(line)
                    if r["collapsed_at"] is not None and r["id"] not in picked:
                        picked.append(r["id"])
                except (json.JSONDecodeError, KeyError) as e:
                    die(f"{a.collapsed}:{n}: not a mujoco_execute.py line ({e!r})")
    jobs = []
    for sid in picked:
        if sid not in scenes:
            die(f"{a.plans}: order {sid}, which is not in {a.scenes}")
        if sid not in graph_g:
            die(f"{a.graph_g}: no plan for scene {sid}")
        plan, source = (own[sid], "own") if sid in own else (graph_g[sid], "graph-g")
        if a.vary == "twin" and (sid not in walls or sid not in sights):
            die(f"{a.walls} / {a.sight}: no drawn walls or sight for scene {sid}")
        for w in walls.get(sid, []):
            missing = [b["id"] for b in w["boxes"] if b["id"] not in sights[sid]]
            if missing:
                die(f"{a.walls}: wall {w['id']}: boxes {missing} are not in {a.sight}'s line for {sid}")
        jobs.append(
            (scenes[sid], plan, source, a.noise, a.variants, a.seed, a.vary, walls.get(sid), sights.get(sid), a.wider)
        )
    results = map_in_pool(examine, jobs, a.workers, "decidable")
    write_lines(a.out, results)
    und = [r["id"] for r in results if r["undecidable"]]
    print(
        json.dumps(
            {
                "orders": len(results),
                "undecidable": len(und),
                "holds_on_every_variant": sum(
                    1 for r in results if r["holds_on_truth"] and r["standing"] > 0 and not r["undecidable"]
                ),
                "no_standing_variant": sum(1 for r in results if r["holds_on_truth"] and r["standing"] == 0),
                "fails_on_truth": sum(1 for r in results if r["truth_stands"] and not r["holds_on_truth"]),
                "truth_not_held": sum(1 for r in results if not r["truth_stands"]),
                "outside_sight": sum(r.get("outside_sight", 0) for r in results),
                "own_plans": sum(1 for r in results if r["plan"] == "own"),
                "variants": a.variants,
                "noise_m": a.noise,
                "vary": a.vary,
                "undecidable_ids": und,
                "engine": f"mujoco {mujoco.__version__}",
            }
        )
    )


if __name__ == "__main__":
    main()
