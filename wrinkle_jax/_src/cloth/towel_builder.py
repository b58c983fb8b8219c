"""Towels added to a newton ModelBuilder: one towel built once per material, copied per towel.

newton's `ModelBuilder.add_cloth_grid` turns the builder's whole particle list into an array in each of
its triangle and edge passes, so adding n towels one by one to one builder costs O(n^2): a grasp model
of 15 towels of 48 x 48 spent most of its build there, and it grows with the square of the grasps.
`add_towels` builds each material's towel once in a builder of its own and copies it
(`ModelBuilder.add_builder`, linear in what it copies) at every towel; the particles, triangles, edges,
their rest shapes, masses, stiffnesses and the surface labels come out as the one-by-one build makes
them (tests/test_cloth_sim.py compares every array of the two models).
"""
from __future__ import annotations

import numpy as np


def add_towel_grid(builder, cfg, mat, wp) -> None:
    """One flat towel of cfg's grid and extent, centred on the origin, with `mat`'s mass, stretch and
    bending (a TowelConfig each), added to `builder` by newton's add_cloth_grid."""
    (rows, cols), (sx, sy) = cfg.grid_shape, cfg.extent
    builder.add_cloth_grid(
        pos=wp.vec3(-sx / 2, -sy / 2, 0.0), rot=wp.quat_identity(), vel=wp.vec3(0.0, 0.0, 0.0),
        dim_x=cols - 1, dim_y=rows - 1, cell_x=cfg.cell, cell_y=cfg.cell_y,
        mass=mat.areal_density * sx * sy / (rows * cols),
        tri_ke=mat.stretch_stiffness, tri_ka=mat.stretch_stiffness, tri_kd=mat.stretch_damping,
        edge_ke=mat.bending_rigidity / cfg.cell, edge_kd=mat.bending_damping,
        particle_radius=cfg.particle_radius)


def _material_key(mat) -> tuple:
    return (mat.areal_density, mat.stretch_stiffness, mat.stretch_damping, mat.bending_rigidity, mat.bending_damping)


def add_towels(builder, poses, offsets, cfg, materials, newton, wp) -> list[int]:
    """Towel i (rest shape: cfg's flat grid, materials[i]) at poses[i] + offsets[i], in order; returns
    the first particle index of each."""
    templates, starts = {}, []
    for pose, off, mat in zip(poses, offsets, materials):
        key = _material_key(mat)
        if key not in templates:
            templates[key] = newton.ModelBuilder()
            add_towel_grid(templates[key], cfg, mat, wp)
        starts.append(len(builder.particle_q))
        builder.add_builder(templates[key])
        # newton names a surface by its index in the builder it was added to: the template's is 0
        builder.surface_label[-1] = f"surface_{len(builder.surface_label) - 1}"
        # rest shape (triangles, hinges) comes from the flat grid; the start pose replaces positions
        s = starts[-1]
        for j, q in enumerate(np.asarray(pose, np.float64) + off):
            builder.particle_q[s + j] = wp.vec3(*q)
    return starts
