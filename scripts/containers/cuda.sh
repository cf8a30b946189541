#!/usr/bin/env bash
# `make container-image-cuda`: docker/Dockerfile.cuda, built the way scripts/containers/image.sh builds the
# CPU image (same base, same CA secret; no archive). It shares every layer but torch's with wavediff:cpu.
# Without a GPU, or where download.pytorch.org is out of reach (this project's machines), the CPU torch
# wheel of TORCH_WHEELS stands in for the CUDA one (REQUIRE_CUDA=0) and the image is tagged
# wavediff:cuda-cputorch: every other step of the file is built and the image is smoke-tested, but CUDA
# itself is left to a GPU host (docs/containers.md lists what only one can check).
# WAVEDIFF_CUDA_TORCH=index: use the file's own TORCH / TORCH_INDEX_URL even so.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
export DOCKERFILE=docker/Dockerfile.cuda WAVEDIFF_SAVE=0
args=()
if [[ ${WAVEDIFF_CUDA_TORCH:-auto} == index ]] \
        || { [[ -e /dev/nvidiactl ]] && curl -fsS -o /dev/null --max-time 10 https://download.pytorch.org/whl/; }; then
    export WAVEDIFF_IMAGE=${WAVEDIFF_IMAGE:-localhost/wavediff:cuda} TORCH_WHEELS=
    stand_in=0
else
    export WAVEDIFF_IMAGE=${WAVEDIFF_IMAGE:-localhost/wavediff:cuda-cputorch}
    args=(--build-arg "TORCH=torch==2.13.0+cpu" --build-arg REQUIRE_CUDA=0)
    stand_in=1
    log "no GPU or no download.pytorch.org here: the CPU torch wheel stands in for the CUDA one"
fi
"$(dirname "${BASH_SOURCE[0]}")/image.sh" "${args[@]}"

image=$WAVEDIFF_IMAGE
log "smoke test of $image"
cmd=$(podman image inspect --format '{{json .Config.Cmd}}' "$image")
[[ $cmd == '["wavediff","worker","--device","cuda","--heartbeat-file","/tmp/wavediff-worker.alive"]' ]] \
    || { log "unexpected default command: $cmd"; exit 1; }
podman run --rm --read-only --read-only-tmpfs=false --tmpfs /tmp "$image" python3 -c '
import torch
from wavediff.worker.runner import load_pipeline
print("torch", torch.__version__, "CUDA build", torch.version.cuda, "GPU visible", torch.cuda.is_available())
pipe = load_pipeline("chair", "cuda" if torch.cuda.is_available() else "cpu", threads=1)
print("bundled model chair loaded on", "cuda" if torch.cuda.is_available() else "cpu")
' 2>&1 | grep -v 'systemd'
if [[ $stand_in == 1 ]]; then
    log "$image: built and smoke-tested with CPU torch; the CUDA wheel and --device cuda need a GPU host"
fi
