"""Parameter sweeps over a scene set: a settings grid x scenes -> a tidy table (CSV), resumable, sharded.

    >>> from wrinkle_jax import sweep
    >>> items = sweep.sample_scene_items(["center_wrinkle"], seeds=[0], shape=(60, 80))
    >>> rows = sweep.run_sweep(items, sweep.grid(strategy=("highest", "centroid")), progress=False)
    >>> len(rows), sorted(rows[0])[:3]
    (2, ['col', 'distance_m', 'distance_px'])

See `wrinkle_jax._src.sweep` for the table's columns, resuming, and the scale-out across devices
(`sharded_wrinkledness`, `run_sweep(devices=...)`) and processes (`jax.distributed`).
"""
import sys

from ._src import sweep as _impl
from ._src.sweep import (
    MASK_SOURCES,
    SAMPLE_GRASPABLE,
    SceneItem,
    cloth_mask,
    cloth_scene_items,
    comparable,
    default_grid,
    parse_grid,
    feature_judge,
    grasp_one,
    grid,
    init_distributed,
    local_devices,
    machine_info,
    main,
    merge_results,
    pick_grasp,
    read_results,
    run_sweep,
    sample_scene_items,
    scale_window,
    setting_id,
    window_label,
    shardable,
    sharded_wrinkledness,
)

__all__ = list(_impl.__all__)  # the names imported above (tests/test_sweep.py checks)

if __name__ == "__main__":
    sys.exit(main())
