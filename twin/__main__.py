from __future__ import annotations

import sys

from twin.cli import main

sys.exit(main())
