#!/usr/bin/env bash
# Create bench/.venv-peers: a separate Python 3.11 environment for the peer baselines
# (rejax 0.1.3 on gymnax, Stable-Baselines3 2.9.2 on gymnasium). None of these are dependencies
# of jaxrl-robots (pyproject.toml does not name them); the project's own environment is untouched.
#
# Usage (from anywhere):  bash bench/peers/setup_venv.sh
# Re-running reuses the venv and re-installs the pinned versions (a no-op when they are there).
# Environment overrides: PYTHON=/path/to/python3.11, JAX_VERSION=X.Y.Z.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$(cd "$here/.." && pwd)/.venv-peers"

# jax: the version the project itself runs (python -c "import jax; print(jax.__version__)");
# rejax 0.1.3 (needs jax>=0.4.34) trains with it as is.
JAX_VERSION="${JAX_VERSION:-0.10.2}"

py="${PYTHON:-}"
if [[ -z "$py" ]]; then
    if [[ -x /root/.pyenv/versions/3.11.7/bin/python ]]; then
        py=/root/.pyenv/versions/3.11.7/bin/python
    else
        py="$(command -v python3.11)"
    fi
fi
echo "using $py ($("$py" --version 2>&1))"

[[ -x "$venv/bin/python" ]] || "$py" -m venv "$venv"

log="$(mktemp)"
trap 'rm -f "$log"' EXIT
pip_install() {
    # pip's own output, less the noise of absent local index folders; pip's exit status is kept.
    local rc=0
    "$venv/bin/python" -m pip install --quiet "$@" >"$log" 2>&1 || rc=$?
    grep -v "is ignored: it is neither a file nor a directory" "$log" >&2 || true
    return "$rc"
}

pip_install --upgrade pip setuptools wheel
# torch 2.13.0: on this workplace's machines pip finds the CPU wheel already on disk
# (/opt/wheels, pip's find-links), so nothing large is downloaded. Any other version, or a machine
# without that wheel, pulls the multi-GB CUDA build from PyPI.
pip_install "torch==2.13.0"
# gymnax 0.0.9: gymnax 1.0.x breaks rejax 0.1.3. rejax imports distrax, and distrax 0.1.9 needs
# tfp-nightly (no tensorflow itself); both pinned to the builds this harness was checked with.
pip_install \
    "jax==$JAX_VERSION" "jaxlib==$JAX_VERSION" \
    "rejax==0.1.3" "gymnax==0.0.9" "distrax==0.1.9" "tfp-nightly==0.26.0.dev20261128" \
    "stable-baselines3==2.9.2" "gymnasium"

"$venv/bin/python" - <<'PY'
import importlib.metadata as md
for name in ["jax", "jaxlib", "rejax", "gymnax", "flax", "optax", "distrax", "tfp-nightly", "chex",
             "stable-baselines3", "torch", "gymnasium", "numpy"]:
    try:
        print(f"{name}=={md.version(name)}")
    except md.PackageNotFoundError:
        print(f"{name}: not installed")
import rejax, stable_baselines3  # noqa: F401  (both import)
PY
echo "peer venv ready: $venv/bin/python"
