#!/usr/bin/env bash
# Create (or reuse) the project's virtual environment and install the project into it.
# torch is pinned to 2.13.0 first: on the project's CPU machines pip takes a local CPU wheel for it;
# elsewhere it is an ordinary PyPI install (set TORCH_SPEC to choose another build, e.g. "torch").
#
# A venv that is already set up for the current project files is reused without running pip: the
# stamp file $VENV/.torchrl_delay_setup holds a hash of pyproject.toml and of the torch spec, and
# the installs run again only when they change (the project itself is an editable install, so code
# changes need none). SETUP_FORCE=1 re-installs anyway; deleting the venv starts afresh.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
PYTHON="${PYTHON:-python3}"
TORCH="${TORCH_SPEC:-torch==2.13.0}"
STAMP="$VENV/.torchrl_delay_setup"
want="$("$PYTHON" - "$TORCH" <<'PY'
import hashlib, sys
digest = hashlib.sha256(open("pyproject.toml", "rb").read())
digest.update(b"\0torch spec: " + sys.argv[1].encode())
print(digest.hexdigest())
PY
)"
if [ "${SETUP_FORCE:-0}" != 1 ] && [ -x "$VENV/bin/python" ] && [ -f "$STAMP" ] \
  && [ "$(cat "$STAMP")" = "$want" ]; then
  exit 0  # set up for these project files already
fi
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
rm -f "$STAMP"
"$VENV/bin/python" -m pip install -q --disable-pip-version-check "$TORCH"
"$VENV/bin/python" -m pip install -q --disable-pip-version-check -e ".[all]"
echo "$want" > "$STAMP"
