"""The cloth self-contact filter of a newton model of identical towels, built once and copied per towel.

newton's VBD self-contact skips vertex-triangle and edge-edge pairs that are topological neighbours
(`SolverVBD(particle_topological_contact_filter_threshold=2)`: pairs within one edge ring). It builds
that filter in Python, edge by edge, over the whole model: for a grasp model (`gripper._grasp_model`:
one copy of a scene per grasp) that is most of the model's build time, and it grows with the towels.
Every towel of one grasp model has the same grid, so its filter is the first towel's with the particle,
triangle and edge indices shifted; `ring_filters` builds that one and copies it, and the solver takes
it as its external filter maps with the topological threshold 0 (the same pairs filtered).
"""
from __future__ import annotations

import numpy as np


def _towel_filters(tris: np.ndarray, edges: np.ndarray, n_particles: int):
    """One towel's filters, newton's rule for the threshold 2: a vertex skips the triangles of its
    one-ring neighbours that do not hold it; an edge skips the edges ending at a one-ring neighbour of
    either end that do not end at one of its ends. (vertex sets [P], edge sets [E]) of local indices."""
    ring = [set() for _ in range(n_particles)]
    ends = [set() for _ in range(n_particles)]
    for e, (a, b) in enumerate(edges):
        ring[a].add(b)
        ring[b].add(a)
        ends[a].add(e)
        ends[b].add(e)
    holds = [set() for _ in range(n_particles)]
    for t, tri in enumerate(tris):
        for v in tri:
            holds[v].add(t)
    vertex = []
    for v in range(n_particles):
        s = set().union(*(holds[u] for u in ring[v] if u != v)) if ring[v] else set()
        vertex.append(s - holds[v])
    edge = []
    for a, b in edges:
        near = (ring[a] | ring[b]) - {a, b}
        s = set().union(*(ends[u] for u in near)) if near else set()
        edge.append(s - ends[a] - ends[b])
    return vertex, edge


def ring_filters(model, towels: int) -> tuple[dict, dict]:
    """(vertex -> triangles, edge -> edges) to skip in self-contact, for a newton model of `towels`
    towels of one grid, each a contiguous block of particles, triangles and edges in order (as
    `sim.build_model` adds them)."""
    P, T, E = model.particle_count // towels, model.tri_count // towels, model.edge_count // towels
    if (P * towels, T * towels, E * towels) != (model.particle_count, model.tri_count, model.edge_count):
        raise ValueError(f"ring_filters needs {towels} towels of one grid, got {model.particle_count} particles, "
                         f"{model.tri_count} triangles and {model.edge_count} edges.")
    tris = model.tri_indices.numpy()[:T]
    edges = model.edge_indices.numpy()[:E, 2:4]
    if tris.max(initial=0) >= P or edges.max(initial=0) >= P:
        raise ValueError("ring_filters: the first towel's triangles or edges reach beyond its particles.")
    vertex, edge = _towel_filters(tris, edges, P)
    vertex = [np.array(sorted(s), np.int64) for s in vertex]
    edge = [np.array(sorted(s), np.int64) for s in edge]
    vmap = {k * P + v: (s + k * T).tolist() for k in range(towels) for v, s in enumerate(vertex) if len(s)}
    emap = {k * E + e: (s + k * E).tolist() for k in range(towels) for e, s in enumerate(edge) if len(s)}
    return vmap, emap
