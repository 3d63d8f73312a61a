"""Cleaning and tokenising instruction text, with the limits that keep a parse bounded.

Bad input ends in a clear :class:`ParseError`, never a crash or a hang: non-strings, empty
or word-less text and over-long text are refused; control characters, emoji and other
symbols become spaces; the tokeniser is one linear regular expression.
"""

from __future__ import annotations

import re
import unicodedata

from studio.language._plan import ParseError

MAX_CHARS: int = 1000  # an instruction is a sentence or two; longer text is refused
MAX_TOKENS: int = 200

_TOKEN = re.compile(r"[a-z0-9]+(?:[_'\-][a-z0-9]+)*|[,;.!?:]")
_QUOTES = str.maketrans({"\u2019": "'", "\u2018": "'", "\u02bc": "'", "`": "'"})


def clean(text: object) -> str:
    """Normalised lower-case text with control characters and symbols blanked.

    Raises:
        ParseError: not a string, too long, or without any word.
    """
    if not isinstance(text, str):
        raise ParseError(f"the instruction must be text, got {type(text).__name__}")
    if len(text) > MAX_CHARS:
        raise ParseError(f"the instruction is {len(text)} characters long; at most {MAX_CHARS} are read. "
                         "Say in a sentence what to do, e.g. 'pour the bowl into the pan'")
    text = unicodedata.normalize("NFKC", text).translate(_QUOTES)
    kept = []
    for ch in text:
        kind = unicodedata.category(ch)
        kept.append(" " if kind[0] in "CSZ" and ch != "'" else ch)
    text = re.sub(r"\s+", " ", "".join(kept)).strip().lower()
    if not re.search(r"[a-z]", text):
        raise ParseError("the instruction has no words; say what to do, e.g. 'pour the bowl into the pan'")
    return text


def tokenize(text: str) -> list[str]:
    """Words (``bottle_2``, ``don't``, ``left-hand``) and clause punctuation of cleaned text."""
    tokens = []
    for tok in _TOKEN.findall(text):
        if tok.endswith("'s"):
            tok = tok[:-2]
        tokens.append(tok)
        if len(tokens) >= MAX_TOKENS:
            break
    return tokens


_PLURAL_EXCEPTIONS = frozenset({"glass", "lens", "this", "its", "us", "is", "was", "has", "his",
                                "bus", "gas", "canvas", "always", "towards", "across", "less"})


def singular(word: str) -> str:
    """A plural noun's singular by English spelling rules (``boxes`` -> ``box``)."""
    if len(word) <= 3 or word in _PLURAL_EXCEPTIONS or word.endswith("ss") or not word.endswith("s"):
        return word
    if word.endswith(("shes", "ches", "xes", "sses")):
        return word[:-2]
    if word.endswith("ies"):
        return word[:-3] + "y"
    return word[:-1]
