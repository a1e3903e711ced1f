#!/usr/bin/env bash
# Training throughput against the peer, measured side by side in one sitting: SBX's TD3
# (stable-baselines3 on JAX, tests/peer/sbx_td3.py) on this package's optimality environment
# (amcbf.envs, filter `linear`), and `xtask train` for `shielded` (the same algorithm with the
# same filter in the loop), `linear` and `amcbf` on the scenario itself, same seed, one thread
# each, interleaved, REPS times; prints each run's env steps per second, the medians and the
# ratios, then what 10x SBX allows per env step against the products of one update alone (the
# floor). Ours runs twice per method: in f64 and with the learner's large products in f32
# (`training.products=f32`, the scenarios' default); both set explicitly.
#
#   bash tests/peer/ratio.sh [PYTHON] [REPS]
#
# PYTHON is an interpreter with the package and its clients installed (default
# target/clients-venv/bin/python: `python3 -m venv target/clients-venv && target/clients-venv/bin/pip
# install -r crates/python/requirements-clients.txt ./crates/python`). A measurement, not a test,
# and not in CI. Run it on an idle machine (it prints `uptime` before and after).
#
# Both sides count env steps over 220 training episodes (one update per step after the 500-step
# warm-up), at the exploration noise 0.2 of the earlier peer runs. SBX's wall time is its
# training alone; ours is the whole `train` run with the learning curve switched off
# (`training.eval_every=0`), so it still includes one 20-episode evaluation at the end: the
# ratio is, if anything, low.
set -euo pipefail

root=$(cd "$(dirname "$0")/../.." && pwd)
py=${1:-$root/target/clients-venv/bin/python}
reps=${2:-3}
# The mirror's budget (its copy of the scenario from before the plateau-rule budgets), on both
# sides: equal settings.
episodes=220
[ -x "$py" ] || { echo "ratio.sh: $py is not an executable Python (see the header)" >&2; exit 1; }
"$py" -c "import amcbf.envs, sbx" || { echo "ratio.sh: $py lacks amcbf or sbx (see the header)" >&2; exit 1; }

cd "$root"
cargo build --release -p xtask --quiet
xtask=$root/target/release/xtask
work=$(mktemp -d /tmp/amcbf-peer.XXXXXX)
trap 'rm -rf "$work"' EXIT

lscpu | grep "Model name" | sed 's/  */ /g'
echo "cores: $(nproc); before: $(uptime)"

export JAX_PLATFORMS=cpu OMP_NUM_THREADS=1 \
  XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \
  RAYON_NUM_THREADS=1


ours() { # method rep products -> steps/s
  local dir=$work/$1-$2-$3
  "$xtask" train --scenario scenarios/optimality.toml --method "$1" --seed 0 \
    --episodes "$episodes" --set training.eval_every=0 --set evaluation.episodes=20 \
    --set training.products="$3" --set training.noise.sigma=0.2 --out "$dir" >/dev/null 2>&1
  python3 - "$dir/run.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))["result"]
print(f'{sum(e["steps"] for e in r["episodes"]) / r["seconds"]:.1f}')
PY
}

peer_run() { # rep -> steps/s
  local out=$work/sbx-$1.json
  "$py" "$root/tests/peer/sbx_td3.py" --seed 0 --episodes "$episodes" --noise 0.2 \
    --out "$out" >/dev/null 2>&1
  python3 - "$out" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
print(f'{d["env_steps"] / d["train_wall_s"]:.1f}')
PY
}

declare -a L A S L32 A32 H32
for rep in $(seq 1 "$reps"); do
  S+=("$(peer_run "$rep")")
  H32+=("$(ours shielded "$rep" f32)")
  L+=("$(ours linear "$rep" f64)")
  A+=("$(ours amcbf "$rep" f64)")
  L32+=("$(ours linear "$rep" f32)")
  A32+=("$(ours amcbf "$rep" f32)")
  echo "sitting $rep: SBX ${S[-1]} steps/s, shielded-f32 ${H32[-1]}, linear ${L[-1]}, amcbf ${A[-1]}, linear-f32 ${L32[-1]}, amcbf-f32 ${A32[-1]}"
done

# The floor: the matrix products of one real `linear` update alone, replayed on faer's kernels
# (`train.update_linear.products_f64` / `_f32`), against the time per env step that 10x SBX allows.
"$xtask" bench --quick --only train.update_linear --json "$work/bench.json" >/dev/null

python3 - "${S[*]}" "${L[*]}" "${A[*]}" "${L32[*]}" "${A32[*]}" "${H32[*]}" "$work/bench.json" <<'PY'
import json, statistics as st, sys
s, l, a, l32, a32, h32 = ([float(x) for x in arg.split()] for arg in sys.argv[1:7])
rows = {r["name"]: r["median_us"] for r in json.load(open(sys.argv[7]))["rows"]}
ms, ml, ma, ml32, ma32, mh32 = (st.median(v) for v in (s, l, a, l32, a32, h32))
print(f"shielded-f32 / SBX = {mh32 / ms:.2f}x (the same algorithm and filter)")
print(f"medians (env steps/s): SBX {ms:.0f}, linear {ml:.0f}, amcbf {ma:.0f}, linear-f32 {ml32:.0f}, amcbf-f32 {ma32:.0f}")
print(f"linear / SBX = {ml / ms:.2f}x; amcbf / SBX = {ma / ms:.2f}x; amcbf / linear = {ma / ml:.2f}")
print(f"f32 products: linear / SBX = {ml32 / ms:.2f}x; amcbf / SBX = {ma32 / ms:.2f}x; amcbf / linear = {ma32 / ml32:.2f}")
budget = 1e6 / (10 * ms)
p64, p32 = rows["train.update_linear.products_f64"], rows["train.update_linear.products_f32"]
print(f"10x SBX = {10 * ms:.0f} env steps/s = {budget:.0f} us per step, update and all; the products of one "
      f"linear update alone take {p64:.0f} us in f64 ({p64 / budget:.2f}x that), {p32:.0f} us in f32 ({p32 / budget:.2f}x)")
PY
echo "after: $(uptime)"
