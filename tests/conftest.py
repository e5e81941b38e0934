"""Shared test setup: the repo root on sys.path so `submission`, `training`, `evaluate` import as in the docs."""

import sys
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

warnings.filterwarnings("ignore")
