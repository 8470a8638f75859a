#!/usr/bin/env python3
"""Which executed plans unload a box that overhangs its supports (a development tool).

Reads a scene file (`stackpick scenes --count N --seed S --out scenes.jsonl`, the same walls
`plan-bench --structures N --seed S` generates) and the plans `plan-bench --out FILE` wrote,
walks each plan of one planner step by step on the true geometry and flags a step when the box
it takes out rests on a box U that stays, nothing else then rests on U, and U's supports left
(the floor, or the x-span of the boxes it rests on) do not cover every centre of mass the rack's
hidden truth can give it (`--share`: within 15 % of its width of its centre, as `warehouse`
draws it). Such a U stood on the load that goes; with its centre of mass where the hidden truth
put it, it tips when the centre lies beyond its supports. The chance of that, with the centre
drawn uniformly as `warehouse` draws it, is the share of the range that lies outside; the
script sums it over the plans (1 - the product over a plan's flags) as the tips to expect, and
prints it beside the collapses the plans met in plan-bench's execution. With `--vanish FILE`
(the same plan-bench run without `--pull-m-s`, `--drag-share` set as with it) it also counts how
many of the collapses happen when boxes vanish instead of being pulled.

    python3 scripts/overhang_risk.py --scenes scenes.jsonl --plans out.jsonl [--vanish v.jsonl]
"""
import argparse
import json
import sys

TOL_M = 0.005  # a face within 5 mm of another's top rests on it (the scenes are exact)


def rests(upper, lower):
    overlap = min(upper["x"] + upper["w"], lower["x"] + lower["w"]) - max(upper["x"], lower["x"])
    return overlap > 0.0 and abs(lower["y"] + lower["h"] - upper["y"]) < TOL_M


def flags(scene, order, share):
    boxes = {b["id"]: b for b in scene["boxes"]}
    left = set(boxes)
    out = []
    for step, taken in enumerate(order):
        if taken not in left:
            continue
        left.discard(taken)
        for u in sorted(left):
            ub = boxes[u]
            if not rests(boxes[taken], ub):
                continue
            if any(rests(boxes[x], ub) for x in left if x != u):
                continue  # still loaded: left out (the rule looks at U alone)
            spans = [(0.0, ub["w"])] if ub["y"] < TOL_M else []
            for x in left:
                xb = boxes[x]
                if x != u and rests(ub, xb):
                    spans.append((max(ub["x"], xb["x"]) - ub["x"],
                                  min(ub["x"] + ub["w"], xb["x"] + xb["w"]) - ub["x"]))
            if not spans:
                continue
            s0, s1 = min(a for a, _ in spans), max(b for _, b in spans)
            lo, hi = (0.5 - share) * ub["w"], (0.5 + share) * ub["w"]
            outside = max(0.0, s0 - lo) + max(0.0, hi - s1)
            if outside > 1e-9:
                out.append({"step": step, "taken": taken, "unloaded": u,
                            "chance": min(1.0, outside / (hi - lo))})
    return out


def lines(path):
    try:
        with open(path) as f:
            return f.readlines()
    except OSError as e:
        sys.exit(f"{path}: cannot read: {e.strerror}")


def plans_of(path, planner):
    rows = {}
    for n, line in enumerate(lines(path), 1):
        try:
            r = json.loads(line)
        except json.JSONDecodeError as e:
            sys.exit(f"{path}: line {n}: not JSON: {e}")
        for p in r["plans"]:
            if p["plan"]["planner"] == planner:
                rows[r["id"]] = p
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", required=True)
    ap.add_argument("--plans", required=True)
    ap.add_argument("--vanish")
    ap.add_argument("--planner", default="min")
    ap.add_argument("--share", type=float, default=0.15)
    ap.add_argument("--list", action="store_true", help="print every collapse with its flags")
    a = ap.parse_args()
    scenes = {}
    for n, line in enumerate(lines(a.scenes), 1):
        try:
            s = json.loads(line)
        except json.JSONDecodeError as e:
            sys.exit(f"{a.scenes}: line {n}: not JSON: {e}")
        scenes[s["id"]] = s
    plans = plans_of(a.plans, a.planner)
    vanish = plans_of(a.vanish, a.planner) if a.vanish else None
    executed = flagged = collapsed = both = both_at_step = 0
    expected = 0.0
    also_vanish = 0
    for sid, p in plans.items():
        if sid not in scenes:
            sys.exit(f"{a.plans}: structure {sid} is not in {a.scenes}")
        if p["plan"]["refused"]:
            continue
        order = [s["box"] for s in p["plan"]["steps"] if s["kind"] in ("set_aside", "pick")]
        f = flags(scenes[sid], order, a.share)
        q = 1.0
        for x in f:
            q *= 1.0 - x["chance"]
        executed += 1
        flagged += bool(f)
        expected += 1.0 - q
        c = p["collapsed_at"]
        if c is not None:
            collapsed += 1
            both += bool(f)
            both_at_step += any(x["step"] == c for x in f)
            if vanish is not None and sid not in vanish:
                sys.exit(f"{a.vanish}: structure {sid} has no {a.planner} plan")
            if vanish is not None and vanish[sid]["collapsed_at"] is not None:
                also_vanish += 1
            if a.list:
                print(sid, "collapsed at step", c, "moved", p["moved"], "flags", f, file=sys.stderr)
    print(json.dumps({
        "planner": a.planner, "share": a.share, "plans_executed": executed,
        "plans_flagged": flagged, "expected_tips_in_flagged": round(expected, 1),
        "collapses": collapsed, "collapses_flagged": both,
        "collapses_flagged_at_their_step": both_at_step,
        "collapses_also_when_boxes_vanish": also_vanish if vanish is not None else None,
    }))


if __name__ == "__main__":
    main()
