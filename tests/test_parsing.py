"""parse_speed_curvature: every answer shape models write, the history echo, implausible values, garbled
numbers, and any string at all (tests/test_parsing_real.py holds it to 11,724 real answers)."""
import json
import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from openemma.parsing import (MAX_ABS_CURVATURE_PER_M, MAX_OUTPUT_CHARS, SPEED_RANGE_MPS, STATUSES, ParseResult,
                              parse_speed_curvature)

PAIRS = [(5.0 + 0.25 * i, round(0.002 * i - 0.006, 4)) for i in range(10)]
MINUS = "\u2212"


def _flat(pairs):
    return [v for p in pairs for v in p]


def _fmt(s, k):
    return f"[{s}, {k}]"


ANSWER = "Final answer: " + ", ".join(_fmt(s, k) for s, k in PAIRS)


FORMATS = {
    "final answer, nested list": "Reasoning first.\nFinal answer: [" + ", ".join(_fmt(s, k) for s, k in PAIRS) + "]",
    "tuples after Answer:": "Answer: " + ", ".join(f"({s}, {k})" for s, k in PAIRS),
    "markdown bold marker and code fence": "**Final Answer:**\n```\n" + "\n".join(_fmt(s, k) for s, k in PAIRS) + "\n```",
    "markdown bullets": "Prediction:\n" + "\n".join(f"- ({s}, {k})" for s, k in PAIRS),
    "numbered list with units": "\n".join(f"{i + 1}. ({s} m/s, {k} 1/m)" for i, (s, k) in enumerate(PAIRS)),
    "latex left/right": r"\[ \left[ " + r", \; ".join(rf"\left( {s}, {k} \right)" for s, k in PAIRS) + r" \right] \]",
    "latex inline": r"The plan is \(" + ", ".join(rf"\left[{s}, {k}\right]" for s, k in PAIRS) + r"\).",
    "json list of lists": json.dumps([list(p) for p in PAIRS]),
    "json objects": json.dumps([{"speed": s, "curvature": k} for s, k in PAIRS]),
    "keyed prose": "; ".join(f"speed = {s} m/s, curvature = {k}" for s, k in PAIRS),
    "parallel lists": ("speeds (m/s): [" + ", ".join(str(s) for s, _ in PAIRS) + "]\n"
                       "curvatures (1/m): [" + ", ".join(str(k) for _, k in PAIRS) + "]"),
    "unicode minus": "Final answer: " + ", ".join(_fmt(s, str(k).replace("-", MINUS)) for s, k in PAIRS),
    "exponents": "Final answer: " + ", ".join(f"[{s:.3e}, {k:.3e}]" for s, k in PAIRS),
    "latex times ten": "Final answer: " + ", ".join(f"[{s}, {k * 1000:g} \\times 10^{{-3}}]" for s, k in PAIRS),
    "space separated numpy style": "Final answer: [" + " ".join(f"[{s} {k}]" for s, k in PAIRS) + "]",
}


@pytest.mark.parametrize("name", FORMATS)
def test_every_answer_shape_gives_the_ten_pairs(name):
    r = parse_speed_curvature(FORMATS[name])
    assert r.status == "complete", (name, r.message)
    assert _flat(r.pairs) == pytest.approx(_flat(PAIRS), abs=1e-9)


def test_the_answer_after_the_final_marker_wins_over_pairs_in_the_reasoning():
    text = ("If I kept [9.0, 0.1] for a while I would hit the car, so no.\n"
            "Final answer: " + ", ".join(_fmt(s, k) for s, k in PAIRS))
    assert parse_speed_curvature(text).pairs == PAIRS
    # a marker with nothing after it falls back to the text
    assert parse_speed_curvature(", ".join(_fmt(s, k) for s, k in PAIRS) + "\nFinal answer: see above").status == "complete"


def test_without_marker_the_last_complete_block_is_the_answer():
    decoy = "Option A: " + ", ".join(_fmt(1.0, 0.0) for _ in range(10))
    text = decoy + "\nI pick option B: " + ", ".join(_fmt(s, k) for s, k in PAIRS)
    assert parse_speed_curvature(text).pairs == PAIRS


def test_span_points_at_the_answer_in_the_original_text():
    text = FORMATS["unicode minus"]
    r = parse_speed_curvature(text)
    start, end = r.span
    assert text[start] == "[" and text[end - 1] == "]" and str(PAIRS[-1][0]) in text[start:end]


HISTORY = [(4.0, 0.0), (4.2, 0.001), (4.4, 0.002), (4.6, 0.002), (4.8, 0.002)]


def test_pairs_repeating_the_history_are_not_the_answer():
    hist_text = ", ".join(_fmt(s, k) for s, k in HISTORY)
    answer = ", ".join(_fmt(s, k) for s, k in PAIRS)
    # the model restates its input, then answers (the original code took the restated history)
    r = parse_speed_curvature(f"You drove {hist_text}. So next: {answer}", history=HISTORY)
    assert r.status == "complete" and r.pairs == PAIRS and "history" in r.message
    # glued into one list
    r = parse_speed_curvature(f"[{hist_text}, {answer}]", history=HISTORY)
    assert r.pairs == PAIRS
    # rounded when restated
    rounded = ", ".join(f"[{s:.1f}, {k:.3f}]" for s, k in HISTORY)
    assert parse_speed_curvature(f"History {rounded}; plan {answer}", history=HISTORY).pairs == PAIRS
    # the history after the answer is dropped too: another candidate is there
    r = parse_speed_curvature(f"Plan {answer}. You drove {hist_text}.", history=HISTORY)
    assert r.status == "complete" and r.pairs == PAIRS and "dropped 1 repeat" in r.message
    # nothing but the history: that is the answer (issue 14: it was "none"), and the message says so
    r = parse_speed_curvature(f"The car drove {hist_text}.", history=HISTORY)
    assert r.status == "partial" and r.pairs == HISTORY and "the same as the given history" in r.message
    assert parse_speed_curvature(f"The car drove {hist_text}.").pairs == HISTORY


def test_an_answer_equal_to_the_history_is_the_answer_when_it_is_the_only_one():
    """Stopped at a red light, "stay stopped" after a stopped history was counted unparsed (LightEMMA runs)."""
    stopped = [(0.0, 0.0)] * 6
    for text in ["[(0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)]",
                 "[0.0, 0.0] [0.0, 0.0] [0.0, 0.0] [0.0, 0.0] [0.0, 0.0] [0.0, 0.0]",
                 "Final answer: " + ", ".join(_fmt(0.0, 0.0) for _ in range(6))]:
        r = parse_speed_curvature(text, history=stopped, n_future=6)
        assert r.status == "complete" and r.pairs == stopped and "the same as the given history" in r.message
    # a model that restates the stop and then pulls away: the restated stop is the echo
    go = [(0.5 * i, 0.0) for i in range(1, 7)]
    text = "You are stopped: " + ", ".join(_fmt(*p) for p in stopped) + ". Plan: " + ", ".join(_fmt(*p) for p in go)
    r = parse_speed_curvature(text, history=stopped, n_future=6)
    assert r.status == "complete" and r.pairs == go and "dropped 1 repeat" in r.message


def test_constant_motion_equal_to_the_history_is_still_an_answer():
    const = [(6.0, 0.0)] * 10
    text = ", ".join(_fmt(s, k) for s, k in const)
    assert parse_speed_curvature("Final answer: " + text, history=const).status == "complete"
    assert parse_speed_curvature(f"History {text}. Final answer: {text}", history=const).status == "complete"
    assert parse_speed_curvature(f"History {text}. I keep it: {text}", history=const).status == "complete"
    # a constant answer longer than a constant history is not cut by the echo rule
    assert parse_speed_curvature("Final answer: " + text, history=[(6.0, 0.0)] * 5).status == "complete"


def _with_fifth(bad: str) -> str:
    return "Final answer: " + ", ".join([_fmt(s, k) for s, k in PAIRS[:4]] + [bad] + [_fmt(s, k) for s, k in PAIRS[5:]])


@pytest.mark.parametrize("bad, value, why", [
    ("[70.0, 0.01]", (70.0, 0.01), "speed 70 m/s is above 60 m/s"),
    ("[-1.0, 0.01]", (-1.0, 0.01), "speed -1 m/s is below 0 m/s"),
    ("[5.0, 0.9]", (5.0, 0.9), "curvature 0.9 1/m is beyond +-0.5 1/m"),
    ("[1e300, -2]", (1e300, -2.0), "speed 1e+300 m/s is above 60 m/s"),
])
def test_implausible_values_are_kept_as_written_and_flagged(bad, value, why):
    """Issue 14: they were "invalid"; they are the model's answer, so a score sees them and a summary counts them."""
    r = parse_speed_curvature(_with_fifth(bad))
    assert r.status == "complete" and r.pairs[4] == value and r.pairs[:4] == PAIRS[:4] and r.pairs[5:] == PAIRS[5:]
    assert f"pair 5: {why}" in r.implausible and "implausible: pair 5" in r.message
    assert len(r.implausible) == (2 if bad == "[1e300, -2]" else 1)
    assert parse_speed_curvature(ANSWER).implausible == ()


def test_a_model_reversing_to_a_stop_is_a_complete_answer_with_flags():
    """Real Qwen2.5-VL answers (LightEMMA runs, scene-0310 frame 12 and scene-0311 frame 7)."""
    r = parse_speed_curvature("[(0.0, 0.0), (-0.1, 0.0), (-0.2, 0.0), (-0.3, 0.0), (-0.4, 0.0), (-0.5, 0.0)]",
                              n_future=6)
    assert r.status == "complete" and [s for s, _ in r.pairs] == [0.0, -0.1, -0.2, -0.3, -0.4, -0.5]
    assert r.implausible == tuple(f"pair {i}: speed -0.{i - 1} m/s is below 0 m/s" for i in range(2, 7))
    assert "implausible: pair 2: speed -0.1 m/s is below 0 m/s (and 4 more)" in r.message
    r = parse_speed_curvature("[(1.919, 0.08), (1.669, 0.088), (1.214, 0.103)]", n_future=6)
    assert r.status == "partial" and r.implausible == ()


@pytest.mark.parametrize("bad", ["[nan, 0.0]", "[5.0, inf]", "[1e999, 0.0]", "[5.0, -∞]"])
def test_non_finite_values_are_invalid_not_passed_on(bad):
    r = parse_speed_curvature(_with_fifth(bad))
    assert r.status == "invalid" and r.pairs == [] and "pair 5 is not finite" in r.message


# Real answers that ast.literal_eval cannot read (LightEMMA runs), and garbled numbers of the same kind.
UNREADABLE = {
    "decimal point lost": "[(3.7640.002), (3.8, 0.002), (3.9, 0.002), (4.0, 0.001), (4.1, 0.0), (4.2, 0.0)]",
    "two decimal points": "[(1.2.3, 0.1), (1.4, 0.1), (1.5, 0.1), (1.6, 0.1), (1.7, 0.1), (1.8, 0.1)]",
    "garbled pair inside": "[(1.2, 0.1), (1.3, 0.1), (1.2.3, 0.1), (1.5, 0.1), (1.6, 0.1), (1.7, 0.1)]",
    "garbled pair without commas": "[(1.2 0.1) (1.3 0.1) (1.4 0.1) (1.5.0.1) (1.6 0.1) (1.7 0.1)]",
    "garbled last pair": "[(1.2, 0.1), (1.3, 0.1), (1.4, 0.1), (1.5, 0.1), (1.6, 0.1), (1.70.1)]",
    "three numbers": "[(1.2, 0.1), (1.3, 0.1, 0.2), (1.4, 0.1), (1.5, 0.1), (1.6, 0.1), (1.7, 0.1)]",
    # Llama-3.2-11B, scene-1030 frame 4: arithmetic left in the first speed
    "arithmetic in one pair": "[(6.269+0.5, -0.001), (6.719, -0.001), (7.169, -0.001), (7.619, -0.001), "
                              "(8.069, -0.001), (8.519, -0.001)]",
    # GPT-4o, scene-0601 frame 7: four numbers in the first list, a word in the last
    "stray word": "[0.0, 0.0, 0.5, 0.0], [0.25, 0.0], [0.5, 0.0], [0.75, 0.0], [1.0, 0.0], [1.25,ujet 0]",
}


@pytest.mark.parametrize("name", UNREADABLE)
def test_numbers_that_cannot_be_read_make_the_answer_invalid_not_shifted(name):
    """Closing the gap would give five pairs, each a step early; the message names the garbled text."""
    r = parse_speed_curvature(UNREADABLE[name], n_future=6)
    assert r.status == "invalid" and r.pairs == [] and "cannot be read as two numbers" in r.message, r.message


@pytest.mark.parametrize("text", [
    "[(7.159-0.5, 0.002), (6.612-0.5, 0.002), (6.104-0.5, 0.002), (5.596-0.5, 0.002), (5.088-0.5, 0.002)]",
    "[7.9, 0.005, 7.6, 0.005, 7.4, 0.005, 7.2, 0.006, 7.0, 0.006, 6.8, 0.006]",  # flat: pairs or not?
    "[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
    "[11.478 0.0, 11.528 0.0, 11.578 0.0, 11.628 0.0, 11.678 0.0, 11.728 0.0]",
    "[1.376, -0.007, 1.073, 0.001, 0.922, 0.033, 0.884, -0.044, 0.922, 0.033, 0.884, -0.044, 0.922, 0.",
])
def test_real_answers_without_any_readable_pair_are_none(text):
    """Real answers of the runs (arithmetic everywhere, flat lists, a runaway flat list cut off)."""
    r = parse_speed_curvature(text, n_future=6)
    assert r.status == "none" and r.pairs == [] and r.message == "no (speed, curvature) pairs found"


@pytest.mark.parametrize("text", [
    "[(5.59, -0.001) (5.59, -0.001) (5.59, -0.001) (5.59, -0.001) (5.59, -0.001) (5.59, -0.002)]",
    "[8.55, -0.004] [8.81, -0.003] [9.07, -0.002] [9.33, -0.001] [9.59, 0.0] [9.85, 0.001]",
    "[7.758 0.001] [7.858 0.001] [7.958 0.0] [8.058 0.0] [8.158 -0.001] [8.258 0.0]",
    "[4.787 -0.058) (4.537 -0.054) (4.287 -0.05) (4.037 -0.047) (3.787 -0.044) (3.537 -0.04)]",
    "[4.152,-0.001][4.012,-0.001][3.872,-0.002][3.732,-0.002][3.592,-0.001][3.452,-0.001]",
])
def test_real_answers_missing_commas_or_a_bracket_give_every_number_in_order(text):
    """GPT-4o wrote 230 answers like these, which ast.literal_eval cannot read: the numbers are all there."""
    r = parse_speed_curvature(text, n_future=6)
    numbers = [float(t) for t in re.findall(r"-?\d+\.\d+", text)]
    assert r.status == "complete" and _flat(r.pairs) == numbers


def test_numbers_of_prose_beside_an_answer_do_not_make_it_unreadable():
    """Only a number that is another item of the list (past a comma or bracket, not part of a phrase) is junk."""
    three = "[" + ", ".join(_fmt(s, k) for s, k in PAIRS[:3]) + "]"
    for text in [ANSWER + " (10 pairs, 0.5 s apart)", "Final answer:\n1. " + ANSWER[len("Final answer: "):],
                 "[5.0, 0.0] was option 1, and 2 more. " + ANSWER, f"{three} (3 pairs)", f"{three}, 3 pairs",
                 f"I plan for 3\n{three}", f"(dt 0.5 s) {three}", f"Step 2: {three}"]:
        r = parse_speed_curvature(text)
        assert r.status in ("complete", "partial") and r.pairs[:3] == PAIRS[:3], (text, r.message)


def test_partial_none_and_extra_pairs():
    r = parse_speed_curvature("Final answer: [[5.0, 0.0], [5.1, 0.0], [5.2, 0.0]]")
    assert r.status == "partial" and len(r.pairs) == 3 and "3 of 10" in r.message
    assert parse_speed_curvature("I would slow down a little and keep the lane.").status == "none"
    assert parse_speed_curvature("").status == "none"
    r = parse_speed_curvature("Final answer: " + ", ".join(_fmt(5.0, 0.0) for _ in range(12)))
    assert r.status == "complete" and len(r.pairs) == 10 and "first 10 of 12" in r.message
    assert parse_speed_curvature("[[1, 0]]", n_future=1).status == "complete"


def test_non_text_input_gives_a_status():
    assert parse_speed_curvature(None).status == "none"
    assert parse_speed_curvature(b"Final answer: [[5.0, 0.0]]").status == "partial"
    assert parse_speed_curvature(12345).status == "invalid"
    assert parse_speed_curvature("[1, 0]", history=[("x", None)]).status == "invalid"


def test_long_adversarial_text_gets_a_status():
    """benchmarks/parser_bench.py times these shapes; here they only have to come back with a status."""
    texts = ["[" + "1" * 50_000, "[1" + " " * 50_000 + "x", "speed: [" + "1, " * 20_000 + "x",
             "final answer " * 5_000 + "[1, 2" * 5_000, "(" * 30_000 + "1, 2", "speed = 1 " + " " * 50_000 + ",x"]
    for text in texts:
        assert parse_speed_curvature(text).status in STATUSES, text[:30]


MB = 1_000_000
READ_NOTE = f"read the first {MAX_OUTPUT_CHARS:,} of {MB:,} chars"


def _fill(unit: str, n: int = MB) -> str:
    return (unit * (n // len(unit) + 1))[:n]


# A megabyte of each shape that made a regex backtrack or rescan (runs of blank lines took minutes)
JUNK = {"blank lines": "\n" * MB, "spaces": " " * MB, "blank lines with spaces": _fill(" \n\t"),
        "bullet lines": _fill("*\n"), "brackets": "[" * MB, "empty brackets": _fill("[]"), "digits": "1" * MB,
        "bracket then digits": "[" + "1" * (MB - 1), "final final": _fill("final "),
        "final answer": _fill("final answer "), "answer lines": _fill("Answer:\n"), "speed keys": _fill("speed: 1 "),
        "open speed list": "speeds: [" + _fill("1, ", MB - 9), "latex": _fill("\\left( "), "open tuples": _fill("(1 1 ")}


@pytest.mark.parametrize("name", JUNK)
def test_a_megabyte_without_an_answer_is_none_and_says_how_much_was_read(name):
    r = parse_speed_curvature(JUNK[name])
    assert r.status == "none" and r.pairs == [] and READ_NOTE in r.message, r.message


def test_a_megabyte_with_an_answer_in_front_gives_the_answer():
    r = parse_speed_curvature(ANSWER + "\n" * (MB - len(ANSWER)))  # 80k blank lines after an answer took 55 s
    assert r.status == "complete" and r.pairs == PAIRS and READ_NOTE in r.message
    r = parse_speed_curvature(_fill("[5.0, 0.01], "), history=[(5.0, 0.01)] * 5)
    assert r.status == "complete" and r.pairs == [(5.0, 0.01)] * 10 and "kept the first 10 of" in r.message
    # blank lines before the answer, within the text read
    r = parse_speed_curvature("\n" * (MAX_OUTPUT_CHARS - len(ANSWER)) + ANSWER)
    assert r.status == "complete" and r.pairs == PAIRS and "read the first" not in r.message


def test_text_past_the_read_limit_is_not_read():
    r = parse_speed_curvature("\n" * MAX_OUTPUT_CHARS + ANSWER)
    assert r.status == "none"
    assert f"read the first {MAX_OUTPUT_CHARS:,} of {MAX_OUTPUT_CHARS + len(ANSWER):,} chars" in r.message


@pytest.mark.parametrize("kind", ["numpy", "float32 numpy", "lists", "tuple of tuples"])
def test_history_may_be_any_array_like(kind):
    history = {"numpy": np.array(HISTORY), "float32 numpy": np.array(HISTORY, np.float32),
               "lists": [list(p) for p in HISTORY], "tuple of tuples": tuple(HISTORY)}[kind]
    hist_text, answer = (", ".join(_fmt(s, k) for s, k in pairs) for pairs in (HISTORY, PAIRS))
    r = parse_speed_curvature(f"You drove {hist_text}. So next: {answer}", history=history)
    assert r.status == "complete" and r.pairs == PAIRS and "history" in r.message
    r = parse_speed_curvature(f"The car drove {hist_text}.", history=history)
    assert r.status == "partial" and r.pairs == HISTORY and "the same as the given history" in r.message
    assert parse_speed_curvature(ANSWER, history=np.zeros((0, 2))).status == "complete"


@pytest.mark.parametrize("n_future", [0, -3])
def test_a_non_positive_n_future_is_the_callers_mistake(n_future):
    with pytest.raises(ValueError, match=f"n_future must be at least 1, got {n_future}"):
        parse_speed_curvature("[[1, 0]]", n_future=n_future)


def _check_invariants(r: ParseResult):
    assert isinstance(r, ParseResult) and r.status in STATUSES and isinstance(r.message, str) and r.message
    if r.status == "complete":
        assert len(r.pairs) == 10
    elif r.status == "partial":
        assert 1 <= len(r.pairs) < 10
    else:
        assert r.pairs == [] and r.implausible == ()
    flagged = {int(line.split()[1].rstrip(":")) for line in r.implausible}
    for i, (s, k) in enumerate(r.pairs, 1):
        assert math.isfinite(s) and math.isfinite(k)
        plausible = SPEED_RANGE_MPS[0] <= s <= SPEED_RANGE_MPS[1] and abs(k) <= MAX_ABS_CURVATURE_PER_M
        assert plausible == (i not in flagged), (i, s, k, r.implausible)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text())
def test_any_string_gives_a_result_and_never_raises(text):
    _check_invariants(parse_speed_curvature(text))


_answerish = st.text(alphabet="0123456789.,;-+eE[](){} \n:=\\$finalswerFINALSWERspeedcurvatu∞−", max_size=300)


@settings(max_examples=400, deadline=None)
@given(_answerish, st.lists(st.tuples(st.floats(-100, 100), st.floats(-1, 1)), max_size=12))
def test_answer_like_strings_with_any_history_keep_the_invariants(text, history):
    _check_invariants(parse_speed_curvature(text, history=history))


_prose = st.text(alphabet="abcdefghijklmnopqrstuvwxyz .!?\n", max_size=80)
_pair = st.tuples(st.floats(0, 60, allow_nan=False).map(lambda v: round(v, 3)),
                  st.floats(-0.5, 0.5, allow_nan=False).map(lambda v: round(v, 5)))
_STYLES = [
    lambda ps: "[" + ", ".join(f"[{s}, {k}]" for s, k in ps) + "]",
    lambda ps: ", ".join(f"({s}, {k})" for s, k in ps),
    lambda ps: "\n".join(f"- [{s:.3f}, {k:.5f}]" for s, k in ps),
    lambda ps: json.dumps([{"speed": s, "curvature": k} for s, k in ps]),
    lambda ps: r"\left[ " + ", ".join(rf"\left({s}, {str(k).replace('-', MINUS)}\right)" for s, k in ps) + r" \right]",
    lambda ps: ", ".join(f"[{s:e}, {k:e}]" for s, k in ps),
]


@settings(max_examples=300, deadline=None)
@given(_prose, _prose, st.lists(_pair, min_size=10, max_size=10), st.sampled_from(range(len(_STYLES))),
       st.booleans())
def test_any_valid_answer_in_any_style_inside_prose_round_trips(before, after, pairs, style, marker):
    text = before + ("\nFinal answer: " if marker else "\n") + _STYLES[style](pairs) + "\n" + after
    r = parse_speed_curvature(text)
    assert r.status == "complete", (text, r.message)
    assert _flat(r.pairs) == pytest.approx(_flat(pairs), abs=1e-6)
