"""What aero's pymavlink test scripts share: the import (a missing pymavlink exits
3 with the install command), the one JSON line each prints, and decoding of the
text fields pymavlink hands out as bytes or str.

A script that needs MAVLink 2 sets MAVLINK20 before importing this module:
pymavlink reads it at import.
"""

import json
import sys

try:
    from pymavlink import mavutil
except ImportError:  # pragma: no cover - exercised only on a broken install
    sys.stderr.write(
        "pymavlink is not installed: python3 -m pip install -r tests/requirements.txt\n"
    )
    sys.exit(3)

__all__ = ["mavutil", "out", "text_of", "name_of"]


def out(obj):
    """Prints the script's one JSON object."""
    sys.stdout.write(json.dumps(obj, sort_keys=True) + "\n")
    sys.stdout.flush()


def _text(v):
    if isinstance(v, bytes):
        v = v.decode("utf-8", "replace")
    return v.rstrip("\x00")


def text_of(m):
    """A STATUSTEXT's text."""
    return _text(m.text)


def name_of(m):
    """A PARAM_VALUE's (or PARAM_ERROR's) name."""
    return _text(m.param_id)
