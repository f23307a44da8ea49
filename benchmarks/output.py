"""What the micro-benchmarks share: one result dict, printed as a table or as JSON."""

from __future__ import annotations

import json
from typing import Callable


def emit(result: dict, as_json: bool, print_table: Callable[[dict], None]) -> int:
    """Print `result` (JSON with as_json, else its table); the command's exit status."""
    if as_json:
        print(json.dumps(result, indent=2))
    else:
        print_table(result)
    return 0
