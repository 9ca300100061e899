"""Load a saved tokenizer folder of either kind (FAST or binning)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from h2h.errors import TokenizerError
from h2h.tokenizer.binning import BinningTokenizer
from h2h.tokenizer.fast import FastTokenizer


def load_tokenizer(folder: str | os.PathLike):
    """Load a FAST or binning tokenizer folder (by its ``config.json`` kind)."""
    folder = Path(folder)
    try:
        kind = json.loads((folder / "config.json").read_text()).get("kind")
    except (OSError, ValueError) as err:
        raise TokenizerError(f"{folder} is not a tokenizer folder ({err}); run `h2h tokenizer fit`") from err
    if kind == "binning":
        return BinningTokenizer.load(folder)
    return FastTokenizer.load(folder)
