#!/usr/bin/env bash
# What a user who runs `pip install` meets: a non-editable install of this checkout into a
# new virtual environment, then the installed `nmpc-gym` command run from a directory
# outside the checkout.
#
#     bash scripts/check_install.sh [WORKDIR]
#
# The new environment takes the dependencies from the project's .venv (made by
# scripts/setup.sh) through a .pth line instead of downloading them again; nmpc_gym itself
# is built as a wheel and installed from it, so the checkout is not on its path. Its first runs
# compile the kernels into the new install's cache (minutes).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
bash scripts/setup.sh >/dev/null
WORK=${1:-$(mktemp -d)}
mkdir -p "$WORK"
PY=.venv/bin/python
DEPS=$("$PY" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
"$PY" -m venv --clear "$WORK/venv"  # a WORKDIR used before: its old install must go
SITE=$("$WORK/venv/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
echo "$DEPS" > "$SITE/_nmpc_gym_deps.pth"
rm -rf "$WORK/dist"
"$PY" -m pip wheel --quiet --no-deps --wheel-dir "$WORK/dist" "$ROOT"
"$WORK/venv/bin/python" -m pip install --quiet --no-deps --force-reinstall "$WORK"/dist/nmpc_gym-*.whl
cd "$WORK"
export SDL_VIDEODRIVER=dummy MPLBACKEND=Agg
NG="$WORK/venv/bin/nmpc-gym"
"$WORK/venv/bin/python" - <<'PY'
import nmpc_gym, pathlib, sys
where = pathlib.Path(nmpc_gym.__file__).resolve()
print(f"nmpc_gym {nmpc_gym.__version__} from {where.parent}")
if "site-packages" not in where.parts:
    sys.exit("nmpc_gym was not imported from the new environment's site-packages")
for name in ("evaluate", "train"):
    if (where.parents[1] / name).exists():
        sys.exit(f"a top-level {name!r} was installed into site-packages")
PY
"$NG" --help >/dev/null
"$NG" evaluate --env crane --policy nmpc --policy zero --episodes 2 --out results.jsonl
"$NG" evaluate --env crane --policy ppo --zoo "$ROOT/agents_zoo" --episodes 2 --out results.jsonl
if "$NG" evaluate --env crane --policy ppo --episodes 1 --out none.jsonl 2>err.txt; then
    echo "a shipped agent without a zoo should have been refused" >&2; exit 1
fi
grep -q -- "--zoo" err.txt || { cat err.txt >&2; echo "the refusal should name --zoo" >&2; exit 1; }
# the mixes that read the zoo's files (tuned settings, learned friction) read the given one
"$NG" evaluate --env crane --policy nmpc-tuned --policy nmpc-learned --zoo "$ROOT/agents_zoo" \
    --scenario unmodelled --episodes 1 --out mixes.jsonl
if "$NG" evaluate --env crane --policy nmpc-tuned --episodes 1 --out none.jsonl 2>err.txt; then
    echo "nmpc-tuned without a zoo should have been refused" >&2; exit 1
fi
grep -q "nmpc-gym tune" err.txt || { cat err.txt >&2; echo "the refusal should name the command" >&2; exit 1; }
"$NG" leaderboard --quick --out reports
test -s reports/leaderboard.html && test -s reports/leaderboard.json
echo "check_install: all passed in $WORK"
