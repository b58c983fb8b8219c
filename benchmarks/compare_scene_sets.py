"""Compare two scene sets made from the same seeds (e.g. one time step against another), seed by seed.

    python benchmarks/compare_scene_sets.py wrinkle_jax/data/cloth_scenes_p48_summary.json \
        wrinkle_jax/data/cloth_scenes_p48s8_summary.json --out p48_vs_p48s8.json   (stored: results/scene_sets_comparisons.json)

Reads the JSON summaries that make_scenes.py writes beside each set (stored scenes and the ones rejected
because a particle ended under the table, each with its seed) and, on the seeds both sets simulated,
reports: how many each rejected, how many both kept, and over all shared seeds (rejected ones too: their
lowest particle is the depth they sank to) the paired differences of the lowest and highest particle and
of the share of the towel above 1 cm (median and the seeds where B is higher). With `--states A.npz
B.npz` (the sets themselves) it also reports how far each towel's particles are apart between A and B,
seed by seed (median and largest particle distance; the median and range over towels):

    python benchmarks/compare_scene_sets.py wrinkle_jax/data/cloth_scenes_p48s8_summary.json \
        wrinkle_jax/data/cloth_scenes_p48s8_rested_summary.json --states wrinkle_jax/data/cloth_scenes_p48s8.npz \
        wrinkle_jax/data/cloth_scenes_p48s8_rested.npz --out p48s8_vs_rested.json   (stored there too)
"""
from __future__ import annotations

import argparse
import json

import numpy as np
from wrinkle_jax._src.atomic import write_json


def rows_by_seed(summary: dict) -> dict[int, dict]:
    rows = {int(s["seed"]): dict(s, kept=True) for s in summary["scenes"]}
    rows.update({int(s["seed"]): dict(s, kept=False) for s in summary["rejected_under_table"]})
    return rows


def compare(a: dict, b: dict) -> dict:
    ra, rb = rows_by_seed(a), rows_by_seed(b)
    seeds = sorted(set(ra) & set(rb))
    if not seeds:
        raise ValueError("the two sets share no seed; compare sets made from the same seeds.")
    both = [s for s in seeds if ra[s]["kept"] and rb[s]["kept"]]
    out = {"seeds": len(seeds), "seed_range": [seeds[0], seeds[-1]],
           "rejected": {"a": sum(not ra[s]["kept"] for s in seeds), "b": sum(not rb[s]["kept"] for s in seeds)},
           "rejected_seeds": {"a": [s for s in seeds if not ra[s]["kept"]], "b": [s for s in seeds if not rb[s]["kept"]]},
           "kept_by_both": len(both), "per_seed": []}
    for key in ("z_min", "z_max", "frac_above_1cm"):
        va = np.array([ra[s][key] for s in seeds])
        vb = np.array([rb[s][key] for s in seeds])
        d = vb - va
        out[key] = {"a_median": float(np.median(va)), "b_median": float(np.median(vb)),
                    "median_b_minus_a": float(np.median(d)), "b_higher": int(np.sum(d > 0)), "of": len(seeds)}
    for s in seeds:
        out["per_seed"].append({"seed": s, **{f"{k}_{w}": r[s][k] for w, r in (("a", ra), ("b", rb))
                                              for k in ("kept", "z_min", "z_max", "frac_above_1cm")}})
    return out


def particle_moves(states_a, states_b) -> dict:
    """Per shared seed, the distance of each particle between the two sets' states (same grid needed)."""
    va = {int(t.seed): np.asarray(t.vertices, float) for t in states_a}
    vb = {int(t.seed): np.asarray(t.vertices, float) for t in states_b}
    seeds = sorted(set(va) & set(vb))
    if not seeds:
        raise ValueError("the two state files share no seed; pass the sets the summaries describe.")
    per = []
    for s in seeds:
        if va[s].shape != vb[s].shape:
            raise ValueError(f"seed {s}: {va[s].shape[0]} particles in A, {vb[s].shape[0]} in B; "
                             "particle moves need the same towel grid in both sets.")
        d = np.linalg.norm(vb[s] - va[s], axis=-1)
        per.append({"seed": s, "median_m": float(np.median(d)), "max_m": float(d.max())})
    med = np.array([p["median_m"] for p in per])
    mx = np.array([p["max_m"] for p in per])
    return {"seeds": len(seeds), "median_particle_m": {"median": float(np.median(med)), "min": float(med.min()),
                                                       "max": float(med.max())},
            "farthest_particle_m": {"median": float(np.median(mx)), "min": float(mx.min()), "max": float(mx.max())},
            "per_seed": per}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", help="summary JSON of set A")
    ap.add_argument("b", help="summary JSON of set B")
    ap.add_argument("--states", nargs=2, metavar=("A_NPZ", "B_NPZ"), default=None,
                    help="the two sets' npz files: add each towel's particle moves from A to B")
    ap.add_argument("--out", default=None, help="write the comparison as JSON here")
    args = ap.parse_args(argv)
    with open(args.a) as f:
        a = json.load(f)
    with open(args.b) as f:
        b = json.load(f)
    res = compare(a, b)
    res.update({"a": args.a, "b": args.b})
    print(f"{res['seeds']} shared seeds ({res['seed_range'][0]}-{res['seed_range'][1]}); rejected (a particle under "
          f"the table): A {res['rejected']['a']}, B {res['rejected']['b']}; kept by both {res['kept_by_both']}")
    for key, unit, scale in (("z_min", "mm", 1e3), ("z_max", "cm", 1e2), ("frac_above_1cm", "%", 1e2)):
        r = res[key]
        print(f"{key:>15}: median A {r['a_median'] * scale:.2f} {unit}, B {r['b_median'] * scale:.2f} {unit}, "
              f"paired B-A {r['median_b_minus_a'] * scale:+.2f} {unit}, B higher on {r['b_higher']}/{r['of']}")
    if args.states:
        from wrinkle_jax._src.cloth.state import load_states

        mv = particle_moves(load_states(args.states[0]), load_states(args.states[1]))
        res["particle_moves"] = {**mv, "a_states": args.states[0], "b_states": args.states[1]}
        m, f = mv["median_particle_m"], mv["farthest_particle_m"]
        print(f"particle moves A -> B over {mv['seeds']} towels: median particle {m['median'] * 1e3:.2f} mm "
              f"(towels {m['min'] * 1e3:.2f}-{m['max'] * 1e3:.2f}), farthest {f['median'] * 1e3:.1f} mm "
              f"(towels {f['min'] * 1e3:.1f}-{f['max'] * 1e3:.1f})")
    if args.out:
        write_json(args.out, res, indent=1)


if __name__ == "__main__":
    main()
