#!/usr/bin/env bash
# One stage of a GPU-machine session (after the Warp parts are in /root/wparts, see
# ../shared/device/README.md; newton's wheel comes in .device/ with the last part). Writes under $OUT.
#   bash benchmarks/device_session.sh scenes   # unpack Warp + newton, simulate the stored scene set
#   bash benchmarks/device_session.sh grasps   # the simulated-gripper check of the labels, on those scenes
#   bash benchmarks/device_session.sh bench    # issue 5 GPU timings (Warp micro-benchmark + scales.py)
set -u
stage=${1:?stage: scenes, grasps or bench}
mkdir -p /root/site
if [ ! -d /root/site/warp ]; then cat /root/wparts/warp.part* | xz -d -T0 | tar -x -C /root/site; fi
if [ ! -d /root/site/newton ] && ls .device/newton-*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --target /root/site .device/newton-*.whl
fi
export PYTHONPATH=/root/site:$PWD NCCL_NVLS_ENABLE=0
ln -sfn ../kernels wrinkle_jax/kernels
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu-$stage.txt" 2>&1
case $stage in
scenes)
  timeout 560 python3 benchmarks/make_scenes.py --count "${COUNT:-240}" --batch "${BATCH:-120}" --device cuda:0 \
    --budget-s "${BUDGET:-300}" --verbose --out "$OUT/cloth_scenes_default.npz" > "$OUT/make_scenes.txt" 2>&1
  echo "make_scenes rc=$?" >> "$OUT/make_scenes.txt"
  cp "$OUT/cloth_scenes_default.npz" /root/scenes.npz
  grep -v "^Module" "$OUT/make_scenes.txt" | tail -60 ;;
grasps)
  timeout "${GRASP_S:-300}" python3 benchmarks/grasp_check.py --scenes-file /root/scenes.npz --set default \
    --scenes "${SCENES:-24}" --per-scene 3 --batch 72 --device cuda:0 --out "$OUT" > "$OUT/grasp_check.txt" 2>&1
  echo "grasp_check rc=$?" >> "$OUT/grasp_check.txt"
  grep -v "^Module" "$OUT/grasp_check.txt" | tail -20 ;;
bench)
  timeout 240 python3 benchmarks/warp_kernels.py --device cuda --batch 32 --windows 15,33,65 --scenes masked \
    --json "$OUT/warp_kernels_cuda_b32.json" > "$OUT/warp_kernels_b32.txt" 2>&1
  echo "warp_kernels b32 rc=$?" >> "$OUT/warp_kernels_b32.txt"
  timeout 90 python3 benchmarks/warp_kernels.py --device cuda --batch 1 --windows 33 --scenes masked --no-check \
    --json "$OUT/warp_kernels_cuda_b1.json" > "$OUT/warp_kernels_b1.txt" 2>&1
  echo "warp_kernels b1 rc=$?" >> "$OUT/warp_kernels_b1.txt"
  timeout 230 python3 benchmarks/scales.py --device gpu --sections targets,memory --backends jax,warp \
    --peers plain-jax --voting soft --batch 32 --repeats 5 --budget 3 --out "$OUT" --tag gpu-targets \
    > "$OUT/scales_gpu.txt" 2>&1
  echo "scales rc=$?" >> "$OUT/scales_gpu.txt"
  tail -30 "$OUT/warp_kernels_b32.txt"; tail -8 "$OUT/warp_kernels_b1.txt"; tail -40 "$OUT/scales_gpu.txt" ;;
esac
