"""Model text -> [(speed_mps, curvature_per_m)] with an explicit status, never an exception.

MLLMs write their answer in many shapes: `[[5.0, 0.01], ...]`, `(5.0, 0.01), ...`, LaTeX
(`\\left[ 5.0, 0.01 \\right]`, `\\(...\\)`), JSON objects with speed/curvature keys, two parallel
lists, inside markdown code fences or bold text, with unicode minus signs and exponents. The
parser reads the text after the final answer marker ("Final answer", "Final prediction", or a line
starting with "Answer:") when there is one, else the whole text, and:

- drops a run of pairs that only repeats the history the prompt gave (the original code took the
  first pairs it found, which were often the model restating its input);
- prefers the last block of at least `n_future` adjacent pairs (the answer usually comes last);
- rejects non-finite or physically absurd values instead of passing them on to integration.

Status: "complete" (n_future pairs), "partial" (fewer), "none" (no answer found), "invalid"
(an answer with values outside SPEED_RANGE_MPS / MAX_ABS_CURVATURE_PER_M, or not finite).

Time is linear in the text, and only the first MAX_OUTPUT_CHARS characters are read, so that any
text at all parses in milliseconds.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Literal, Sequence, get_args

N_FUTURE = 10
# No answer is near this long (ten pairs and their reasoning are a few kB); longer model output is a
# runaway generation. The planner cuts every answer here before it is parsed, stored or shown, and the
# parser reads no further either: even linear, the regex passes cost up to ~0.7 us per character on
# some texts (0.3-0.7 s for a megabyte of pairs or brackets), so bounding the text bounds the time.
MAX_OUTPUT_CHARS = 65536
# 60 m/s is 216 km/h, far above any nuScenes drive; a car cannot reverse in this planner's output.
SPEED_RANGE_MPS = (0.0, 60.0)
# 0.5 1/m is a 2 m turning radius, well inside what any road car can steer (about 0.2 1/m).
MAX_ABS_CURVATURE_PER_M = 0.5
# How far an echoed history value may be from the one given (the model may round it).
HISTORY_TOLERANCE = (0.06, 0.0006)  # m/s, 1/m
MIN_HISTORY_FOR_ECHO = 3  # shorter histories match real predictions by chance

Status = Literal["complete", "partial", "none", "invalid"]
STATUSES: tuple[Status, ...] = get_args(Status)


@dataclass(frozen=True)
class ParseResult:
    pairs: list[tuple[float, float]]
    status: Status
    message: str
    span: tuple[int, int] | None = field(default=None, compare=False)  # the answer's text[start:end]


_MINUS = re.compile(r"[\u2212\u2012\u2013\u2014\uFE63\uFF0D](?=\s?[\d.])")
_LATEX_DROP = re.compile(r"\\(?:left|right|big{1,2}[lr]?|Big{1,2}[lr]?)(?![A-Za-z])|\\[,;:! ]|\\q?quad\b|\\(?=[{}])|\$")
_LATEX_DELIM = re.compile(r"\\[()\[\]]")
_LATEX_WRAP = re.compile(r"\\(?:text|mathrm|textbf|mathbf|operatorname)\s*\{([^{}]*)\}")

_NUM = (r"(?:[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
        r"(?:\s*(?:\\times|\\cdot|[×·*])\s*10\s*\^\s*\{?\s*[-+]?\d+\s*\}?)?"
        r"|[-+]?(?<![A-Za-z])(?:nan|inf(?:inity)?)(?![A-Za-z])|[-+]?∞)")
_UNIT = r"(?:\s*(?:m\s*/\s*s|mps|1\s*/\s*m|/\s*m|m\s*\^\s*\{?-1\}?|rad\s*/\s*m))?"
_SEP = r"(?:\s*[,;]\s*|\s+)"
_PAIR = re.compile(r"[\[({]\s*(" + _NUM + ")" + _UNIT + _SEP + "(" + _NUM + ")" + _UNIT + r"\s*[\])}]",
                   re.IGNORECASE)
_KEYED = re.compile(r"\b(?:speed|velocity|v)\b[\"']?\s*[:=]\s*(" + _NUM + ")" + _UNIT
                    + r"\s*(?:[,;]\s*)?(?:and\s+)?[\"']?\b(?:curvature|k|c)\b[\"']?\s*[:=]\s*(" + _NUM + ")",
                    re.IGNORECASE)
_LIST = r"\[\s*((?:" + _NUM + ")(?:" + _SEP + "(?:" + _NUM + r"))*)\s*\]"
_SPEED_LIST = re.compile(r"\bspeeds?\b[^\[\n]{0,40}" + _LIST, re.IGNORECASE)
_CURV_LIST = re.compile(r"\bcurvatures?\b[^\[\n]{0,40}" + _LIST, re.IGNORECASE)
_NUM_RE = re.compile(_NUM, re.IGNORECASE)
# The line-start prefix must not cross a newline: `[\W_]*` did, so every blank line rescanned all
# the blank lines after it (quadratic: 80k blank lines took a minute).
_MARKER = re.compile(r"final\s+(?:answer|prediction|output|trajectory)|^(?:[^\w\n]|_)*answer\s*[:：]",
                     re.IGNORECASE | re.MULTILINE)
# What may stand between two pairs of one block: separators, brackets, bullets, list numbers.
_GAP = re.compile(r"(?:[\s,;\[\](){}|*\-•·\\]|\d{1,2}[.):](?!\d)|\band\b)*")


def _blank(m: re.Match) -> str:
    return " " * len(m.group(0))


def _unwrap(m: re.Match) -> str:
    return " " * (m.start(1) - m.start()) + m.group(1) + " " * (m.end() - m.end(1))


def _normalize(text: str) -> str:
    """Plain ASCII signs and no LaTeX spacing/sizing commands, keeping every character's position."""
    text = _MINUS.sub("-", text)
    text = _LATEX_WRAP.sub(_unwrap, text)
    text = _LATEX_DROP.sub(_blank, text)
    return _LATEX_DELIM.sub(_blank, text)


def _number(token: str) -> float:
    token = token.strip().replace(" ", "")
    if "∞" in token:
        return -math.inf if token.startswith("-") else math.inf
    m = re.match(r"(.*?)(?:\\times|\\cdot|[×·*])10\^\{?([-+]?\d+)\}?$", token)
    try:
        if m:
            return float(m.group(1)) * 10.0 ** int(m.group(2))
        return float(token)
    except (ValueError, OverflowError):
        return math.inf


@dataclass
class _Found:
    start: int
    end: int
    speed: float
    curvature: float


def _pairs_in(text: str, pos: int = 0) -> list[_Found]:
    """Pairs in text[pos:]: bracketed or keyed pairs, else two parallel speed/curvature lists."""
    found = [_Found(m.start(), m.end(), _number(m.group(1)), _number(m.group(2)))
             for pattern in (_PAIR, _KEYED) for m in pattern.finditer(text, pos)]
    found.sort(key=lambda f: f.start)
    kept: list[_Found] = []
    for f in found:  # a keyed pair inside braces matches both patterns
        if not kept or f.start >= kept[-1].end:
            kept.append(f)
    if kept:
        return kept
    speeds, curvs = list(_SPEED_LIST.finditer(text, pos)), list(_CURV_LIST.finditer(text, pos))
    if speeds and curvs:
        s, c = speeds[-1], curvs[-1]
        sv = [_number(t) for t in _NUM_RE.findall(s.group(1))]
        cv = [_number(t) for t in _NUM_RE.findall(c.group(1))]
        if len(sv) == len(cv) and len(sv) >= 2:
            lo, hi = min(s.start(), c.start()), max(s.end(), c.end())
            return [_Found(lo, hi, a, b) for a, b in zip(sv, cv)]
    return []


def _same(run: list[_Found], history: list[tuple[float, float]]) -> bool:
    ts, tk = HISTORY_TOLERANCE
    return len(run) == len(history) and all(
        abs(f.speed - s) <= ts and abs(f.curvature - k) <= tk for f, (s, k) in zip(run, history))


def _blocks(text: str, found: list[_Found]) -> list[list[_Found]]:
    """Group pairs that only separators, brackets, bullets or list numbers keep apart."""
    blocks: list[list[_Found]] = []
    for f in found:
        if blocks and _GAP.fullmatch(text, blocks[-1][-1].end, f.start):
            blocks[-1].append(f)
        else:
            blocks.append([f])
    return blocks


def _without_echo(blocks: list[list[_Found]], history: list[tuple[float, float]], n_future: int,
                  after_marker: bool) -> tuple[list[list[_Found]] | None, str]:
    """Blocks minus those repeating the history; None when the history is all there is.

    A whole block equal to the history before the last block is an echo. A single block equal to
    the history is an echo too, unless it follows the answer marker and has n_future pairs (then it is
    the model's answer: constant motion). A history run glued to the front of a longer answer is
    dropped only when n_future pairs remain.
    """
    n = len(history)
    echoes = [b for b in blocks[:-1] if _same(b, history)]
    if echoes:
        return [b for b in blocks if not any(b is e for e in echoes)], f"; dropped {len(echoes)} repeat(s) of the history"
    if len(blocks) == 1 and _same(blocks[0], history):
        return (blocks, "") if after_marker and n == n_future else (None, "")
    found = [f for b in blocks for f in b]
    for i in range(len(found) - n - n_future + 1):
        if _same(found[i:i + n], history):
            kept = found[:i] + found[i + n:]
            return [kept], f"; dropped {n} pairs repeating the history"
    return blocks, ""


def _check(pairs: list[_Found]) -> str | None:
    lo, hi = SPEED_RANGE_MPS
    for i, p in enumerate(pairs, 1):
        if not (math.isfinite(p.speed) and math.isfinite(p.curvature)):
            return f"pair {i} is not finite: ({p.speed}, {p.curvature})"
        if not lo <= p.speed <= hi:
            return f"pair {i}: speed {p.speed:g} m/s is outside {lo:g}..{hi:g} m/s"
        if abs(p.curvature) > MAX_ABS_CURVATURE_PER_M:
            return f"pair {i}: curvature {p.curvature:g} 1/m is beyond +-{MAX_ABS_CURVATURE_PER_M:g} 1/m"
    return None


def parse_speed_curvature(text: str, history: Sequence[Sequence[float]] | None = None,
                          n_future: int = N_FUTURE) -> ParseResult:
    """Read up to `n_future` (speed m/s, curvature 1/m) pairs from model output.

    `history`: the (speed, curvature) pairs the prompt showed the model, oldest first (any array-like:
    a list of pairs, an (N, 2) numpy array); pairs that only repeat them are not taken as the answer.
    Whatever the text, the result has a status; only a non-positive `n_future` raises (ValueError),
    since that is the caller's mistake, not the model's. Text past MAX_OUTPUT_CHARS is not read (the
    message says so).
    """
    if n_future < 1:
        raise ValueError(f"n_future must be at least 1, got {n_future!r}")
    if text is None:
        return ParseResult([], "none", "no text")
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    if not isinstance(text, str):
        return ParseResult([], "invalid", f"expected text, got {type(text).__name__}")
    try:
        hist = [] if history is None else [(float(s), float(k)) for s, k in history]
    except (TypeError, ValueError):
        return ParseResult([], "invalid", "history must be (speed, curvature) pairs")
    if len(text) <= MAX_OUTPUT_CHARS:
        return _parse(_normalize(text), hist, n_future)
    r = _parse(_normalize(text[:MAX_OUTPUT_CHARS]), hist, n_future)
    return dataclasses.replace(r, message=f"{r.message}; read the first {MAX_OUTPUT_CHARS:,} of {len(text):,} chars")


def _parse(norm: str, hist: list[tuple[float, float]], n_future: int) -> ParseResult:
    found, where, markers = [], "in the text", list(_MARKER.finditer(norm))
    for m in reversed(markers[-3:]):  # the last marker that any pair follows
        found = _pairs_in(norm, m.end())
        if found:
            where = f"after {m.group(0).strip()!r}"
            break
    after_marker = bool(found)
    if not found:
        found = _pairs_in(norm)
    if not found:
        return ParseResult([], "none", "no (speed, curvature) pairs found")

    blocks, note = _blocks(norm, found), ""
    if len(hist) >= MIN_HISTORY_FOR_ECHO:
        blocks, note = _without_echo(blocks, hist, n_future, after_marker)
        if blocks is None:
            return ParseResult([], "none", f"the only pairs ({len(hist)}) repeat the given history")
    long_blocks = [b for b in blocks if len(b) >= n_future]
    chosen = long_blocks[-1] if long_blocks else [f for b in blocks for f in b]
    if len(chosen) > n_future:
        note += f"; kept the first {n_future} of {len(chosen)}"
        chosen = chosen[:n_future]
    span = (chosen[0].start, chosen[-1].end)

    problem = _check(chosen)
    if problem:
        return ParseResult([], "invalid", f"{problem} ({where})", span)
    pairs = [(p.speed, p.curvature) for p in chosen]
    status = "complete" if len(pairs) == n_future else "partial"
    return ParseResult(pairs, status, f"{len(pairs)} of {n_future} pairs {where}{note}", span)
