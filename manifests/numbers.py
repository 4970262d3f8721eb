"""Numbers typed on a command line: one strict grammar of plain ASCII decimals, for every part.

Python's `int()` and `float()` accept far more than a person means to type: `1_0` (10), full-width
and other Unicode digits (`２`, `٢`), surrounding whitespace, `nan`, `inf` and `infinity`, and
`1e999` (inf). A typo or a pasted look-alike must be refused, not read as some other number, so
every number parsed from command-line text (`--perturb`, `--range`, space sizes, the CLIs' number
options) goes through `parse_int` / `parse_float`:

| kind | grammar (full match) |
|---|---|
| whole number | `[+-]?[0-9]+` |
| decimal | `[+-]?([0-9]+(\\.[0-9]+)?|\\.[0-9]+)([eE][+-]?[0-9]+)?`, finite |

Both refuse text over `MAX_CHARS` before parsing it. Each raises `ValueError` with a message
naming the text; callers wrap it in their own error (a `ConfigError`, click's usage error).
"""
from __future__ import annotations

import math
import re
import unicodedata

MAX_CHARS = 64  # far more than any number a person types; keeps int() off 10^4300-digit text
WHOLE = re.compile(r"[+-]?[0-9]+")
DECIMAL = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]+)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
WHOLE_FORM = "digits 0-9 with an optional sign, e.g. 3 or -1"
DECIMAL_FORM = "digits 0-9 with an optional sign, decimal point and exponent, e.g. 2, 0.05 or 1e-3"


def parse_int(text: object) -> int:
    """`text` as a whole number, if it is written as one (see the module's grammar)."""
    if not isinstance(text, str) or len(text) > MAX_CHARS or not WHOLE.fullmatch(text):
        raise ValueError(f"'{_show(text)}' is not a whole number ({WHOLE_FORM}){_why(text)}")
    return int(text)


def parse_float(text: object) -> float:
    """`text` as a finite float, if it is written as a plain decimal (see the module's grammar)."""
    if not isinstance(text, str) or len(text) > MAX_CHARS or not DECIMAL.fullmatch(text):
        raise ValueError(f"'{_show(text)}' is not a number ({DECIMAL_FORM}){_why(text)}")
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"'{_show(text)}' is not a number: it is beyond the largest finite float")
    return value


def _show(text: object) -> str:
    # like manifests.identifiers.show (not imported: the CLIs parse their options with this module)
    shown = str(text)
    return repr(shown[:MAX_CHARS])[1:-1] + (f"... ({len(shown)} characters)" if len(shown) > MAX_CHARS else "")


def _why(text: object) -> str:
    """What in `text` a reader might not see: a look-alike digit, a `_` separator, the length."""
    text = str(text)
    if len(text) > MAX_CHARS:
        return f": longer than {MAX_CHARS} characters"
    foreign = next((ch for ch in text if not ch.isascii()), None)
    if foreign is not None:
        name = unicodedata.name(foreign, "a character without a name")
        return f": U+{ord(foreign):04X} ({name}) is not an ASCII character"
    if "_" in text:
        return ": no _ between digits"
    return ""
