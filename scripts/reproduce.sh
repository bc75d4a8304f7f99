#!/usr/bin/env bash
# The full reproduction (issue 16): scripts/reproduce.py with the same options (--dry-run, --jobs, --help ...).
set -euo pipefail
cd "$(dirname "$0")/.."
exec python scripts/reproduce.py "$@"
