"""Diagnose the physics judge on scenes: per grasp the plan heights and the particles in the closed
hand at the end of the close, the lift and the hold (the judge's `_in_hand`, and with wider margins).

    python tools/judge_diag.py /tmp/f1_plateau.npz /tmp/f1_crumpled.npz [--hand three_finger] [--scene K]
Grasps the highest particle of scene K (default the first) of each file. With --verdicts: the judge's
verdict (judge.judge_grasps, JUDGE_GRIPPER) of every scene of every file at its highest particle, one
newton model per grid and material (family_eval's grouping), one JSON line per scene.
"""
import argparse
import dataclasses

import numpy as np

from wrinkle_jax._src.cloth import gripper as G
from wrinkle_jax._src.cloth.judge import JUDGE_GRIPPER, _in_hand
from wrinkle_jax._src.cloth.scene import load_scenes


def _highest(scene):
    v = np.concatenate([t.vertices for t in scene.towels])
    k = int(np.argmax(v[:, 2]))
    return float(v[k, 0]), float(v[k, 1])


def verdicts(files, hand):
    """Print the judge's verdict of every scene of `files` at its highest particle."""
    import json
    import time
    from collections import defaultdict

    from wrinkle_jax._src.cloth.judge import judge_grasps
    from wrinkle_jax._src.family_eval import _model_key

    scenes = [s for f in files for s in load_scenes(f)]
    groups = defaultdict(list)
    for i, s in enumerate(scenes):
        groups[_model_key(s)].append(i)
    for idx in groups.values():
        t0 = time.perf_counter()
        vs = judge_grasps([scenes[i] for i in idx], [_highest(scenes[i]) for i in idx], hand)
        for i, v in zip(idx, vs):
            keep = ("success", "held", "towels_lifted", "layers_pinched", "lifted_share", "in_hand_at_lift",
                    "in_hand_at_hold_end", "off_table_share_at_hold", "top", "support", "tip_grip", "finite")
            print(json.dumps(dict(scene=scenes[i].scene_id, family=scenes[i].family, point=v["point"],
                                  **{k: round(v[k], 4) if isinstance(v[k], float) else v[k] for k in keep},
                                  model_wall_s=round(time.perf_counter() - t0, 1))), flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("files", nargs="+")
    ap.add_argument("--hand", default="three_finger")
    ap.add_argument("--scene", type=int, default=0, help="which scene of each file (default the first)")
    ap.add_argument("--verdicts", action="store_true", help="the judge's verdict of every scene instead")
    ap.add_argument("--depth", type=float, default=None,
                    help="override Gripper.depth (e.g. -0.05: the hand stays clear of the cloth; a control)")
    ap.add_argument("--fixed-friction", type=float, default=None, metavar="EPS",
                    help="one friction_epsilon [m/s] throughout, instead of the judge's (the scene's until "
                         "the hand is closed, then 1 mm/s); 1e-3 is the judge before the fix")
    a = ap.parse_args()
    if a.verdicts:
        return verdicts(a.files, a.hand)
    scenes = [load_scenes(f)[a.scene] for f in a.files]
    pts = [_highest(s) for s in scenes]
    g = dataclasses.replace(JUDGE_GRIPPER, hand=a.hand)
    if a.fixed_friction is not None:
        g = dataclasses.replace(g, friction_epsilon=a.fixed_friction, hold_friction_epsilon=None)
    if a.depth is not None:
        g = dataclasses.replace(g, depth=a.depth)
    ends = g.phase_ends()
    orig = g.phase_ends
    # extra snapshots: end of descent, end of close
    extra = {"descend": g.t_descend, "close": g.t_descend + g.t_close, **ends}
    object.__setattr__(g, "phase_ends", lambda: extra)
    res = G.run_grasps(scenes, pts, g)
    object.__setattr__(g, "phase_ends", orig)
    sn = res["snapshots"]
    for i, (s, pl) in enumerate(zip(scenes, res["grasps"])):
        print(f"== {s.family} seed {s.seed} point {pts[i]} top {pl['top']:.4f} support {pl['support']:.4f} "
              f"tip_grip {pl['tip_grip']:.4f} (top-depth {pl['top'] - g.depth:.4f})")
        v0 = sn["start"][i]
        sup = s.support_height(v0[:, 0], v0[:, 1])
        near = np.hypot(v0[:, 0] - pl["pose"].x, v0[:, 1] - pl["pose"].y) < g.opening / 2 + g.finger_radius
        print(f"  start: particles within the open hand's circle {near.sum()}, their z "
              f"{v0[near, 2].min():.4f}..{v0[near, 2].max():.4f}, above support "
              f"{(v0[near, 2] - sup[near]).min():.4f}..{(v0[near, 2] - sup[near]).max():.4f}")
        for name, rise in (("descend", 0.0), ("close", 0.0), ("lift", g.lift), ("hold", g.lift)):
            q = sn[name][i]
            counts = [int(_in_hand(q, g, pl, rise, m).sum()) for m in (0.0, 0.01, 0.02, 0.03)]
            dxy = np.hypot(q[:, 0] - pl["pose"].x, q[:, 1] - pl["pose"].y)
            zrel = q[:, 2] - (pl["tip_grip"] + rise)
            rr = dxy < 0.03
            print(f"  {name:8s} in_hand margin 0/1/2/3 cm: {counts}; particles within 3 cm of axis: {rr.sum()}"
                  f" z-tip_grip {zrel[rr].min() if rr.any() else np.nan:.4f}..{zrel[rr].max() if rr.any() else np.nan:.4f};"
                  f" nearest particle to axis {dxy.min():.4f} at z-tip {zrel[np.argmin(dxy)]:.4f};"
                  f" risen>5cm {np.mean(q[:, 2] - v0[:, 2] > 0.05):.3f}")
        k = int(np.argmax(v0[:, 2]))
        ring = np.hypot(v0[:, 0] - pl["pose"].x, v0[:, 1] - pl["pose"].y) < g.closed_radius + g.finger_radius
        for name in ("start", "descend", "close", "lift"):
            q = sn[name][i]
            print(f"  {name:8s} top particle {k}: xyz {np.round(q[k], 4).tolist()};"
                  f" particles of the closed cylinder (at start, {ring.sum()}): max z {q[ring, 2].max():.4f}")
        # fingers at the close: distance particles - finger capsules
        fq = G._finger_poses(g, g.t_descend + g.t_close, [pl], [np.zeros(3)])
        print("  finger centres at close:", np.round(fq[:, :3], 4).tolist())


if __name__ == "__main__":
    main()
