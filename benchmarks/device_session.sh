#!/usr/bin/env bash
# One stage of a GPU-machine session (after the Warp parts are in /root/wparts, see
# ../shared/device/README.md; newton's wheel comes in .device/ with the last part). Writes under $OUT.
#   bash benchmarks/device_session.sh scenes   # unpack Warp + newton, simulate the stored scene set
#   bash benchmarks/device_session.sh resettle # the stored p48s8 set settled on until at rest (SET=name,
#                                              # FIRST_SEED/COUNT: a part; SKIP=npz: leave out the towels done,
#                                              # e.g. SKIP=wrinkle_jax/data/cloth_scenes_p48s8_rested.npz)
#   bash benchmarks/device_session.sh grasps   # the simulated-gripper check of the labels, on those scenes
#                                              # (SET=p48s8_rested SCENES=20 BATCH=60 SEED=1: on a stored set)
#   bash benchmarks/device_session.sh bench    # issue 5 GPU timings (native loops check, scales.py targets; WARPK=1 adds warp_kernels.py,
#                                              # BLOCK=1 the block-shared forward against the thread kernels)
#   bash benchmarks/device_session.sh issue5   # issue 5: scales.py targets (JAX + Warp), the JAX stored-counts A/B, jax_tuning's WINDOW_SUMS,
#                                              # the JAX memory row (RESULTS=dir: a tarball after each step)
#   bash benchmarks/device_session.sh sweep    # issue 8: the default sweep grid over the stored set, on the GPU
#   bash benchmarks/device_session.sh train    # issue 7: the learned scorer at full resolution, on the GPU
# The GPU machine's copy of the git history is stale (its JSON said 940786a for every run of 2026-12-21):
# pass the commit of the working tree, e.g. `WRINKLE_JAX_COMMIT=<git rev-parse HEAD here> bash ... bench`
# (scales.py records it, with what git said there as git_said).
# Pure-Python wheels that the GPU image lacks (flax, optax and their deps, for `train`) come in
# .device/wheels/ with the last part: python3 -m pip download --no-deps --only-binary=:all: \
#   --platform manylinux2014_x86_64 --python-version 3.12 --implementation cp -d .device/wheels \
#   flax optax msgpack PyYAML rich pygments markdown-it-py mdurl treescope typing_extensions absl-py etils
set -u
stage=${1:?stage: scenes, resettle, grasps, bench, issue5, sweep or train}
mkdir -p /root/site "$OUT"
if [ ! -d /root/site/warp ]; then cat /root/wparts/warp.part* | xz -d -T0 | tar -x -C /root/site; fi
if [ ! -d /root/site/newton ] && ls .device/newton-*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --target /root/site .device/newton-*.whl
fi
if [ ! -d /root/site/flax ] && ls .device/wheels/*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --target /root/site .device/wheels/*.whl
fi
export PYTHONPATH=/root/site:$PWD NCCL_NVLS_ENABLE=0
ln -sfn ../kernels wrinkle_jax/kernels
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu-$stage.txt" 2>&1
case $stage in
scenes)
  timeout "${SCENES_S:-560}" python3 benchmarks/make_scenes.py --count "${COUNT:-300}" --batch "${BATCH:-100}" --device cuda:0 \
    --substeps "${SUBSTEPS:-8}" --iterations "${ITERATIONS:-5}" --max-frames "${MAX_FRAMES:-360}" --budget-s "${BUDGET:-300}" --verbose --out "$OUT/cloth_scenes_default.npz" > "$OUT/make_scenes.txt" 2>&1
  echo "make_scenes rc=$?" >> "$OUT/make_scenes.txt"
  cp "$OUT/cloth_scenes_default.npz" /root/scenes.npz
  grep -v "^Module" "$OUT/make_scenes.txt" | tail -60 ;;
resettle)  # issue 6: the stored 48 x 48 set settled on until each towel is at rest (net-motion rule)
  timeout "${RESETTLE_S:-560}" python3 benchmarks/make_scenes.py --resettle "${SET:-p48s8}" --batch "${BATCH:-102}" \
    --first-seed "${FIRST_SEED:-0}" ${COUNT:+--count "$COUNT"} ${SKIP:+--skip $SKIP} --device cuda:0 --max-frames "${MAX_FRAMES:-360}" --budget-s "${BUDGET:-300}" --verbose \
    --out "$OUT/cloth_scenes_${SET:-p48s8}_rested.npz" > "$OUT/resettle.txt" 2>&1
  echo "resettle rc=$?" >> "$OUT/resettle.txt"
  grep -v "^Module" "$OUT/resettle.txt" | tail -40 ;;
grasps)
  # SET=name: a stored set (e.g. p48s8_rested: 60 grasps of 48 x 48 towels took 139-300 s on an H100);
  # without it the scenes the `scenes` stage made on this machine
  if [ -n "${SET:-}" ]; then src=(--set "$SET"); else src=(--scenes-file /root/scenes.npz --set default); fi
  timeout "${GRASP_S:-300}" python3 benchmarks/grasp_check.py "${src[@]}" --seed "${SEED:-0}" \
    --scenes "${SCENES:-24}" --per-scene 3 --batch "${BATCH:-72}" --device cuda:0 --out "$OUT" > "$OUT/grasp_check.txt" 2>&1
  echo "grasp_check rc=$?" >> "$OUT/grasp_check.txt"
  grep -v "^Module" "$OUT/grasp_check.txt" | tail -20 ;;
bench)
  if [ "${NATIVEK:-1}" = 1 ]; then  # the native inner loops on CUDA: checked against the reference, timed beside the Warp-language ones
    WRINKLE_JAX_NATIVE_LOOPS=all timeout 150 python3 benchmarks/warp_kernels.py --device cuda --batch 32 --windows 33 \
      --scenes masked --no-jax --native none,all --repeats 3 --json "$OUT/warp_kernels_cuda_native.json" \
      > "$OUT/warp_kernels_native.txt" 2>&1
    echo "warp_kernels native rc=$?" >> "$OUT/warp_kernels_native.txt"; grep -v "^Module" "$OUT/warp_kernels_native.txt" | tail -14
  fi
  if [ "${BLOCK:-0}" = 1 ]; then  # the block-shared forward against the thread kernels: checked, then timed (batch 32 and 1)
    timeout 200 python3 benchmarks/cuda_scratch.py --caps 6144 --block none/none,cuda/none,none/cuda,cuda/cuda \
      --json "$OUT/cuda_scratch_block.json" > "$OUT/cuda_scratch_block.txt" 2>&1
    echo "cuda_scratch block rc=$?" >> "$OUT/cuda_scratch_block.txt"; grep -v "^Module" "$OUT/cuda_scratch_block.txt" | tail -8
    for b in ${BLOCK_BATCHES:-32 1}; do
      timeout 200 python3 benchmarks/warp_kernels.py --device cuda --batch $b --windows 15,33,65 --scenes masked,full \
        --no-jax --block none,cuda ${BLOCK_DIMS:+--block-dims $BLOCK_DIMS} --repeats 5 $([ $b = 1 ] && echo --no-check) --json "$OUT/warp_kernels_cuda_block_b$b.json" \
        > "$OUT/warp_kernels_block_b$b.txt" 2>&1
      echo "warp_kernels block b$b rc=$?" >> "$OUT/warp_kernels_block_b$b.txt"; grep -v "^Module" "$OUT/warp_kernels_block_b$b.txt" | tail -40
    done
  fi
  if [ "${WARPK:-0}" = 1 ]; then
    timeout 240 python3 benchmarks/warp_kernels.py --device cuda --batch 32 --windows 15,33,65 --scenes masked \
      --json "$OUT/warp_kernels_cuda_b32.json" > "$OUT/warp_kernels_b32.txt" 2>&1
    echo "warp_kernels b32 rc=$?" >> "$OUT/warp_kernels_b32.txt"; tail -30 "$OUT/warp_kernels_b32.txt"
  fi
  # peak memory: one backend per process (JAX on CUDA keeps a running peak that no row can reset); MEMORY=0 skips
  for be in $([ "${MEMORY:-1}" = 1 ] && echo jax warp); do
    timeout 90 python3 benchmarks/scales.py --device gpu --sections memory --backends $be --peers "" --voting soft \
      --repeats 3 --budget 2 --out "$OUT" --tag gpu-memory-$be > "$OUT/scales_gpu_memory_$be.txt" 2>&1
    echo "scales memory $be rc=$?" >> "$OUT/scales_gpu_memory_$be.txt"; grep -E "^memory|peak memory|rc=" "$OUT/scales_gpu_memory_$be.txt"
  done
  timeout "${BENCH_S:-300}" python3 benchmarks/scales.py --device gpu --sections targets --backends jax,warp \
    --peers plain-jax --voting soft --batch 32 --repeats 5 --budget 3 --out "$OUT" --tag gpu-targets \
    > "$OUT/scales_gpu.txt" 2>&1
  echo "scales rc=$?" >> "$OUT/scales_gpu.txt"
  tail -45 "$OUT/scales_gpu.txt" ;;
issue5)  # the JAX backend's A/B on the GPU, then the Warp + JAX targets in one run; RESULTS=dir: a tarball of $OUT after
         # each step (so a call killed at its limit still brings back what finished); BACKENDS=jax: without the
         # Warp parts
  snap() { [ -n "${RESULTS:-}" ] && tar -czf "$RESULTS/results.tgz" -C "$OUT" .; }
  timeout 240 python3 benchmarks/scales.py --device gpu --sections targets --backends "${BACKENDS:-jax,warp}" \
    --peers plain-jax --voting soft --batch 32 --repeats 5 --budget 3 --out "$OUT" --tag gpu-targets \
    > "$OUT/scales_gpu.txt" 2>&1
  echo "scales rc=$?" >> "$OUT/scales_gpu.txt"; grep -v "^Module" "$OUT/scales_gpu.txt" | tail -30; snap
  WRINKLE_JAX_STORE_COUNTS_MB=0 timeout 120 python3 benchmarks/scales.py --device gpu --sections targets --backends jax \
    --peers "" --voting soft --batch 32 --repeats 5 --budget 3 --out "$OUT" --tag gpu-jax-store0 \
    > "$OUT/scales_gpu_store0.txt" 2>&1
  echo "scales store0 rc=$?" >> "$OUT/scales_gpu_store0.txt"; grep -v "^Module" "$OUT/scales_gpu_store0.txt" | tail -12; snap
  timeout 120 python3 benchmarks/jax_tuning.py --chunks 64 --window-sums doubling,matmul \
    --json "$OUT/jax_tuning_window_sums.json" > "$OUT/jax_tuning.txt" 2>&1
  echo "jax_tuning rc=$?" >> "$OUT/jax_tuning.txt"; tail -12 "$OUT/jax_tuning.txt"; snap
  timeout 80 python3 benchmarks/scales.py --device gpu --sections memory --backends jax --peers "" --voting soft \
    --repeats 3 --budget 2 --out "$OUT" --tag gpu-memory-jax > "$OUT/scales_gpu_memory_jax.txt" 2>&1
  echo "scales memory jax rc=$?" >> "$OUT/scales_gpu_memory_jax.txt"; grep -E "^memory|peak memory|rc=" "$OUT/scales_gpu_memory_jax.txt"; snap ;;
sweep)
  timeout "${SWEEP_S:-300}" python3 -m wrinkle_jax.sweep --scenes default --devices all --backend warp --shape 240 320 \
    --out "$OUT/sweep-default-240x320-warp-gpu.csv" --no-progress > "$OUT/sweep_gpu.txt" 2>&1
  rc=$?; echo "sweep rc=$rc" >> "$OUT/sweep_gpu.txt"
  if [ $rc != 0 ] && [ $rc != 124 ]; then  # the sharded path failed: one scene at a time through select_grasp
    timeout "${SWEEP_S:-300}" python3 -m wrinkle_jax.sweep --scenes default --backend warp --shape 240 320 \
      --out "$OUT/sweep-default-240x320-warp-gpu-unsharded.csv" --no-progress >> "$OUT/sweep_gpu.txt" 2>&1
    echo "unsharded sweep rc=$?" >> "$OUT/sweep_gpu.txt"
  fi
  tail -16 "$OUT/sweep_gpu.txt" ;;
train)
  python3 -c "import flax, optax; print('flax', flax.__version__, 'optax', optax.__version__)" > "$OUT/train_gpu.txt" 2>&1
  timeout "${TRAIN_S:-400}" python3 benchmarks/train_scorer.py --device gpu --shape 480 640 --epochs "${EPOCHS:-20}" \
    --learn-steps "${LEARN_STEPS:-30}" --cache-dir /root/tcache --out-dir "$OUT/weights" \
    --results "$OUT/train_scorer-gpu-480x640.json" >> "$OUT/train_gpu.txt" 2>&1
  echo "train rc=$?" >> "$OUT/train_gpu.txt"
  grep -v "^Module" "$OUT/train_gpu.txt" | tail -30 ;;
esac
