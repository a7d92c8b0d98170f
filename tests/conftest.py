from __future__ import annotations

import sys
from pathlib import Path

# tests share small helpers (tests/frames.py); make them importable as top-level modules
sys.path.insert(0, str(Path(__file__).parent))
