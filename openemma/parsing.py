"""Model text -> [(speed_mps, curvature_per_m)] with an explicit status, never an exception.

MLLMs write their answer in many shapes: `[[5.0, 0.01], ...]`, `(5.0, 0.01), ...`, LaTeX
(`\\left[ 5.0, 0.01 \\right]`, `\\(...\\)`), JSON objects with speed/curvature keys, two parallel
lists, inside markdown code fences or bold text, with unicode minus signs and exponents. The
parser reads the text after the final answer marker ("Final answer", "Final prediction", or a line
starting with "Answer:") when there is one, else the whole text, and:

- drops a run of pairs that only repeats the history the prompt gave, when another candidate answer
  is in the text (the original code took the first pairs it found, which were often the model
  restating its input); an answer that is all the text holds is the answer even when it equals the
  history: stopped at a red light, "stay stopped" after a stopped history is right;
- prefers the last block of at least `n_future` adjacent pairs (the answer usually comes last);
- refuses a list with numbers it cannot read where a pair belongs (`(3.7640.002)`, `(1.2.3, 0.1)`,
  `(6.2+0.5, 0.0)`) instead of closing the gap, which would shift every later pair by a step;
- rejects non-finite values, and keeps physically implausible ones (negative speed, speed or
  |curvature| past the limits) as written, listing them in `ParseResult.implausible`: they are what
  the model answered, and a score should see them.

Status: "complete" (n_future pairs), "partial" (fewer), "none" (no answer found), "invalid" (an
answer with a value that is not finite or a pair that cannot be read as two numbers).

On three LightEMMA runs on nuScenes (11,724 real answers, tests/test_parsing_real.py), every answer
that Python's `ast.literal_eval` reads as pairs of numbers parses to exactly those pairs.

Time is linear in the text, and only the first MAX_OUTPUT_CHARS characters are read, so that any
text at all parses in milliseconds.
"""
from __future__ import annotations

import bisect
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
# Plausible values; pairs outside are kept as written and listed in ParseResult.implausible.
# 60 m/s is 216 km/h, far above any nuScenes drive; a car does not reverse in this planner's output
# (models write small negative speeds when "reversing" to a stop).
SPEED_RANGE_MPS = (0.0, 60.0)
# 0.5 1/m is a 2 m turning radius, well inside what any road car can steer (about 0.2 1/m).
MAX_ABS_CURVATURE_PER_M = 0.5
# How far an echoed history value may be from the one given (the model may round it).
HISTORY_TOLERANCE = (0.06, 0.0006)  # m/s, 1/m
MIN_HISTORY_FOR_ECHO = 3  # shorter histories match real predictions by chance
# How far beside an answer's pairs a number that no pair holds makes the list unreadable, and the
# most text between two pairs taken as one garbled pair of their list (one is about 20 characters).
JUNK_REACH = 48

Status = Literal["complete", "partial", "none", "invalid"]
STATUSES: tuple[Status, ...] = get_args(Status)


@dataclass(frozen=True)
class ParseResult:
    pairs: list[tuple[float, float]]
    status: Status
    message: str
    span: tuple[int, int] | None = field(default=None, compare=False)  # the answer's text[start:end]
    # one line per value outside SPEED_RANGE_MPS / MAX_ABS_CURVATURE_PER_M, e.g. "pair 2: speed -0.1 m/s
    # is below 0 m/s"; such pairs are in `pairs` as written, for a record or a summary to count
    implausible: tuple[str, ...] = ()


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
# What may stand between two pairs of one block: separators, brackets, bullets, list numbers; and the
# same read backwards (on reversed text), to find where such a gap in front of a pair begins.
_GAP = re.compile(r"(?:[\s,;\[\](){}|*\-•·\\]|\d{1,2}[.):](?!\d)|\band\b)*")
_GAP_REVERSED = re.compile(r"(?:[\s,;\[\](){}|*\-•·\\]|(?<!\d)[.):]\d{1,2}|\bdna\b)*")
# A number beside a pair that is another item of its list: past a comma, semicolon or bracket ("3\n[[5.0,
# ..." is not), and not the number of a phrase ("[...] (3 pairs)", "(dt 0.5) [..."); the second is read
# on reversed text.
_OPENS_ITEM, _CLOSES_ITEM = frozenset(",;([{"), frozenset(",;)]}")
_ITEM_NUMBER = re.compile(r"[+.]?\d[\d.]*+(?!\s*[^\W\d_])")
_ITEM_NUMBER_REVERSED = re.compile(r"\d[\d.]*+[+-]?(?!\s*[^\W\d_])")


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
    unreadable: bool = False  # numbers that no pair holds, where a pair of the list belongs


def _unreadable(start: int, end: int) -> _Found:
    return _Found(start, end, math.nan, math.nan, unreadable=True)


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


def _number_after(text: str, pos: int, stop: int) -> bool:
    """Whether another item of the list, starting with a number, follows text[pos:] across separators
    (before `stop`, within JUNK_REACH)."""
    stop = min(stop, pos + JUNK_REACH)
    end = _GAP.match(text, pos, stop).end()
    return _ITEM_NUMBER.match(text, end, stop) is not None and not _OPENS_ITEM.isdisjoint(text[pos:end])


def _number_before(text: str, pos: int, stop: int) -> bool:
    """Whether another item of the list, ending with a number, comes before text[pos] across separators
    (after `stop`, within JUNK_REACH)."""
    back = text[max(stop, pos - JUNK_REACH):pos][::-1]
    end = _GAP_REVERSED.match(back).end()
    return _ITEM_NUMBER_REVERSED.match(back, end) is not None and not _CLOSES_ITEM.isdisjoint(back[:end])


def _blocks(text: str, found: list[_Found]) -> list[list[_Found]]:
    """Group pairs that only separators, brackets, bullets or list numbers keep apart.

    Numbers between two pairs that no pair holds (a garbled pair of the list: `(1.2.3, 0.1)`) keep
    the block together with an unreadable entry in their place, so later pairs keep their steps.
    """
    blocks: list[list[_Found]] = []
    for f in found:
        last = blocks[-1][-1] if blocks else None
        if last is not None and _GAP.fullmatch(text, last.end, f.start):
            blocks[-1].append(f)
        elif (last is not None and f.start - last.end <= JUNK_REACH and _number_after(text, last.end, f.start)
              and _number_before(text, f.start, last.end)):
            blocks[-1] += [_unreadable(last.end, f.start), f]
        else:
            blocks.append([f])
    return blocks


def _without_echo(blocks: list[list[_Found]], history: list[tuple[float, float]],
                  n_future: int) -> tuple[list[list[_Found]], str]:
    """Blocks minus the runs that only repeat the history, where another candidate answer remains.

    A whole block equal to the history is dropped while other blocks remain. A history run glued to
    the front of a longer block (the model restates its input, then answers in the same list) is
    dropped only when n_future pairs of that block remain. An answer that is all the text holds stays,
    even when it equals the history (a car that stays stopped, or keeps its speed).
    """
    n = len(history)
    kept = [b for b in blocks if not _same(b, history)]
    if kept and len(kept) < len(blocks):
        return kept, f"; dropped {len(blocks) - len(kept)} repeat(s) of the history"
    for j, b in enumerate(blocks):
        if len(b) >= n + n_future and _same(b[:n], history):
            return blocks[:j] + [b[n:]] + blocks[j + 1:], f"; dropped {n} pairs repeating the history"
    return blocks, ""


def _flanked(text: str, block: list[_Found], found: list[_Found], starts: list[int], lo: int) -> list[_Found]:
    """`block` with an unreadable entry at either end that numbers no pair holds touch (`[(6.2+0.5, 0.0),
    (6.7, 0.0), ...]`: the pairs after them would be a step early). `lo`: where the search for pairs began."""
    i = bisect.bisect_left(starts, block[0].start)
    stop = found[i - 1].end if i else lo
    before = [_unreadable(max(stop, block[0].start - JUNK_REACH), block[0].start)] \
        if _number_before(text, block[0].start, stop) else []
    j = bisect.bisect_right(starts, block[-1].start)
    stop = found[j].start if j < len(found) else len(text)
    after = [_unreadable(block[-1].end, min(stop, block[-1].end + JUNK_REACH))] \
        if _number_after(text, block[-1].end, stop) else []
    return before + block + after


def _check(text: str, pairs: list[_Found]) -> tuple[str | None, tuple[str, ...]]:
    """Why the answer is invalid (a pair that cannot be read, or is not finite), else None; and the
    implausible values of a valid one."""
    lo, hi = SPEED_RANGE_MPS
    odd: list[str] = []
    for i, p in enumerate(pairs, 1):
        if p.unreadable:
            junk = text[p.start:p.end].strip(" \t\n,;")
            return f"pair {i} cannot be read as two numbers: {junk[:40]!r}", ()
        if not (math.isfinite(p.speed) and math.isfinite(p.curvature)):
            return f"pair {i} is not finite: ({p.speed}, {p.curvature})", ()
        if p.speed < lo:
            odd.append(f"pair {i}: speed {p.speed:g} m/s is below {lo:g} m/s")
        elif p.speed > hi:
            odd.append(f"pair {i}: speed {p.speed:g} m/s is above {hi:g} m/s")
        if abs(p.curvature) > MAX_ABS_CURVATURE_PER_M:
            odd.append(f"pair {i}: curvature {p.curvature:g} 1/m is beyond +-{MAX_ABS_CURVATURE_PER_M:g} 1/m")
    return None, tuple(odd)


def parse_speed_curvature(text: str, history: Sequence[Sequence[float]] | None = None,
                          n_future: int = N_FUTURE) -> ParseResult:
    """Read up to `n_future` (speed m/s, curvature 1/m) pairs from model output.

    `history`: the (speed, curvature) pairs the prompt showed the model, oldest first (any array-like:
    a list of pairs, an (N, 2) numpy array); pairs that only repeat them are not taken as the answer
    where the text holds another.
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
    found, where, lo, markers = [], "in the text", 0, list(_MARKER.finditer(norm))
    for m in reversed(markers[-3:]):  # the last marker that any pair follows
        found = _pairs_in(norm, m.end())
        if found:
            where, lo = f"after {m.group(0).strip()!r}", m.end()
            break
    if not found:
        found = _pairs_in(norm)
    if not found:
        return ParseResult([], "none", "no (speed, curvature) pairs found")

    blocks, note = _blocks(norm, found), ""
    echo_rule = len(hist) >= MIN_HISTORY_FOR_ECHO
    if echo_rule:
        blocks, note = _without_echo(blocks, hist, n_future)
    long_blocks = [b for b in blocks if len(b) >= n_future]
    used = long_blocks[-1:] or blocks
    chosen, starts = [], [f.start for f in found]
    for b in used:  # numbers past the n_future-th pair are not read
        chosen += _flanked(norm, b, found, starts, lo)
        if len(chosen) > n_future:
            break
    readable = sum(not f.unreadable for b in used for f in b)
    if readable > n_future:
        note += f"; kept the first {n_future} of {readable}"
    chosen = chosen[:n_future]
    span = (chosen[0].start, chosen[-1].end)

    problem, implausible = _check(norm, chosen)
    if problem:
        return ParseResult([], "invalid", f"{problem} ({where})", span)
    if echo_rule and _same(chosen, hist):
        note += "; the same as the given history"
    if implausible:
        more = f" (and {len(implausible) - 1} more)" if len(implausible) > 1 else ""
        note += f"; implausible: {implausible[0]}{more}"
    pairs = [(p.speed, p.curvature) for p in chosen]
    status = "complete" if len(pairs) == n_future else "partial"
    return ParseResult(pairs, status, f"{len(pairs)} of {n_future} pairs {where}{note}", span, implausible)
