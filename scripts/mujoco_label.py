#!/usr/bin/env python3
"""Independent cross-labeller: MuJoCo rebuilds each scene from its line alone and labels it.

A development tool (not part of the test suite). Needs `pip install mujoco==4.0.1` (works
offline once installed).

Same protocol as stackpick's rapier labeller (README, "Physics labels"):
  1. spawn every box where the file puts it (touching, no drops);
  2. settle 0.5 s with every box present (motion from the spawn is reported as the settle
     motion; a box beyond 1 cm / 2 deg makes the scene base-unstable);
  3. record the settled poses, remove the targets (their geoms stop colliding), simulate 2 s;
  4. unstable iff a remaining box moved > 1 cm or turned > 2 deg from its settled pose.
Besides, from the same settled state, the wall is simulated 2 s more with nothing removed
(`still_*`: how far a box moves when nothing is taken away).

The scene is read as the format defines it and nothing else: a box is the cuboid
[x, x+w] x [y, y+h] x [0, d], mass given or 150 kg/m^3 x volume, one friction coefficient,
restitution 0; a floor from x = 0 to width, uprights at both ends unless side_walls is false.

MuJoCo settings (chosen as MuJoCo's own recommendations for resting contact, not to agree
with rapier): time step 2 ms (MuJoCo's default), implicitfast integrator, elliptic friction cones, Newton
solver (default), contact solref 0.005 s time constant (stiff: boxes sink < 1 mm), condim 3.

Output: one JSON line per scene, `{"id","stable","max_displacement_m","max_rotation_deg",
"moved","base_stable","moved_in_settle","settle_displacement_m","settle_rotation_deg",
"still_displacement_m","still_rotation_deg","engine"}`.

`--noslip N` adds MuJoCo's noslip post-processing (N iterations): friction without the soft
constraints' creep under a sustained load. Not the reference (its labels say `noslip N` in
`engine`); a sensitivity check of walls held by friction alone.

usage: mujoco_label.py --scenes S.jsonl --out labels.jsonl [--workers 2] [--noslip N]
"""

import argparse
import json
import math
import os
import sys
import tempfile
from multiprocessing import Pool

import mujoco
import numpy as np

DENSITY = 150.0
SLAB = 0.05
DT = 0.002
SETTLE_S = 0.5
SIMULATE_S = 2.0
D_THR = 0.01
R_THR = 2.0
# MuJoCo's noslip iterations (0: off, the reference); set by --noslip before the pool forks.
NOSLIP = 0


# A wall MuJoCo "holds still": every box within these over the settle and the 2 s after it
# with nothing removed (the same rule as `stackpick bench agree`).
STILL_M = 0.005
STILL_DEG = 1.0


def holds_still(lab):
    return (
        lab["settle_displacement_m"] < STILL_M
        and lab["settle_rotation_deg"] < STILL_DEG
        and lab["still_displacement_m"] < STILL_M
        and lab["still_rotation_deg"] < STILL_DEG
    )


def die(msg):
    print(f"mujoco_label: {msg}", file=sys.stderr)
    sys.exit(2)


def read_scenes(path):
    scenes = []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                s = json.loads(line)
            except json.JSONDecodeError as e:
                die(f"{path}:{n}: not JSON: {e}")
            for field in ("id", "shelf", "boxes"):
                if field not in s:
                    die(f"{path}:{n}: scene {s.get('id', '?')}: missing field `{field}`")
            for b in s["boxes"]:
                for field in ("id", "x", "y", "w", "h", "d"):
                    if field not in b:
                        die(f"{path}:{n}: scene {s['id']}: box {b.get('id', '?')}: missing field `{field}`")
            scenes.append(s)
    return scenes


def mjcf(scene):
    sh = scene["shelf"]
    mu = scene.get("friction", 0.5)
    w, h, d = sh["width"], sh["height"], sh["depth"]
    parts = [
        '<mujoco model="scene">',
        f'<option timestep="{DT}" gravity="0 -9.81 0" integrator="implicitfast" cone="elliptic"'
        f' noslip_iterations="{NOSLIP}"/>',
        '<default><geom condim="3" solref="0.005 1" solimp="0.95 0.99 0.001" '
        f'friction="{mu} 0.005 0.0001"/></default>',
        "<worldbody>",
        f'<geom name="floor" type="box" pos="{w/2} {-SLAB/2} {d/2}" size="{w/2} {SLAB/2} {d/2}"/>',
    ]
    if sh.get("side_walls", True):
        for i, x in enumerate((-SLAB / 2, w + SLAB / 2)):
            parts.append(
                f'<geom name="upright{i}" type="box" pos="{x} {h/2} {d/2}" size="{SLAB/2} {h/2} {d/2}"/>'
            )
    for b in scene["boxes"]:
        bw, bh, bd = b["w"], b["h"], b["d"]
        m = b.get("mass")
        if m is None:
            m = DENSITY * bw * bh * bd
        cx, cy, cz = b["x"] + bw / 2, b["y"] + bh / 2, bd / 2
        parts.append(
            f'<body name="b{b["id"]}" pos="{cx} {cy} {cz}"><freejoint/>'
            f'<geom name="g{b["id"]}" type="box" size="{bw/2} {bh/2} {bd/2}" mass="{m}"/></body>'
        )
    parts += ["</worldbody>", "</mujoco>"]
    return "\n".join(parts)


def poses(model, data, ids):
    out = {}
    for i in ids:
        bid = model.body(f"b{i}").id
        out[i] = (data.xpos[bid].copy(), data.xquat[bid].copy())
    return out


def motions(ref, now):
    res = {}
    for i, (p0, q0) in ref.items():
        if i not in now:
            continue
        p1, q1 = now[i]
        disp = float(np.linalg.norm(p1 - p0))
        dot = min(1.0, abs(float(np.dot(q0, q1))))
        rot = math.degrees(2.0 * math.acos(dot))
        res[i] = (disp, rot)
    return res


def judge(ms):
    max_d = max((m[0] for m in ms.values()), default=0.0)
    max_r = max((m[1] for m in ms.values()), default=0.0)
    moved = sorted(i for i, (dd, rr) in ms.items() if dd > D_THR or rr > R_THR)
    return max_d, max_r, moved


def steps(seconds):
    return int(round(seconds / DT))


def settled(scene):
    """The scene spawned and settled SETTLE_S: (model, data, ids, spawn poses, settled poses,
    poses after SIMULATE_S more with nothing removed, from a copy of the settled state)."""
    model = mujoco.MjModel.from_xml_string(mjcf(scene))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ids = [b["id"] for b in scene["boxes"]]
    spawn = poses(model, data, ids)
    for _ in range(steps(SETTLE_S)):
        mujoco.mj_step(model, data)
    at_rest = poses(model, data, ids)
    still = mujoco.MjData(model)
    mujoco.mj_copyData(still, model, data)
    for _ in range(steps(SIMULATE_S)):
        mujoco.mj_step(model, still)
    return model, data, ids, spawn, at_rest, poses(model, still, ids)


def label(scene):
    model, data, ids, spawn, at_rest, still = settled(scene)
    sd, sr, moved_in_settle = judge(motions(spawn, at_rest))
    # Nothing removed, from the settled state.
    td, tr, _ = judge(motions(at_rest, still))
    # Targets removed: their geoms no longer collide with anything.
    targets = scene.get("targets", [])
    for t in targets:
        g = model.geom(f"g{t}").id
        model.geom_contype[g] = 0
        model.geom_conaffinity[g] = 0
    for _ in range(steps(SIMULATE_S)):
        mujoco.mj_step(model, data)
    rest = [i for i in ids if i not in targets]
    now = poses(model, data, rest)
    md, mr, moved = judge(motions({i: at_rest[i] for i in rest}, now))
    base_stable = not moved_in_settle
    return {
        "id": scene["id"],
        "case": scene.get("case", 0),
        "stable": base_stable and not moved,
        "max_displacement_m": md,
        "max_rotation_deg": mr,
        "moved": moved,
        "base_stable": base_stable,
        "moved_in_settle": moved_in_settle,
        "settle_displacement_m": sd,
        "settle_rotation_deg": sr,
        "still_displacement_m": td,
        "still_rotation_deg": tr,
        "engine": f"mujoco {mujoco.__version__}" + (f" noslip {NOSLIP}" if NOSLIP else ""),
    }


def map_in_pool(fn, jobs, workers, what):
    """fn over jobs in `workers` processes, in order, with a count on stderr."""
    out = []
    with Pool(workers) as pool:
        for k, r in enumerate(pool.imap(fn, jobs, chunksize=1), 1):
            out.append(r)
            print(f"\r{what}: {k}/{len(jobs)}", end="", file=sys.stderr)
        print(file=sys.stderr)
    return out


def write_lines(path, rows):
    """One JSON line per row, written whole or not at all (a temporary file renamed)."""
    out_dir = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=out_dir, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    os.replace(tmp, path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--noslip", type=int, default=0, help="MuJoCo noslip iterations (0: off)")
    a = ap.parse_args()
    if a.noslip < 0:
        die(f"--noslip {a.noslip}: must be 0 or more")
    global NOSLIP
    NOSLIP = a.noslip
    scenes = read_scenes(a.scenes)
    labels = map_in_pool(label, scenes, a.workers, "mujoco")
    write_lines(a.out, labels)
    stable = sum(1 for lab in labels if lab["stable"])
    print(json.dumps({"count": len(labels), "stable": stable, "out": a.out}))


if __name__ == "__main__":
    main()
