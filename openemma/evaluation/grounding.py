"""Grounded reasoning: are the objects a plan's reasoning names really in the front camera's view?

The reasoning stages' answers (scene description, critical objects) are read for the objects they name,
each with the side, distance, lane or motion the text gives, and each such mention is matched to the
keyframe's ground-truth boxes in CAM_FRONT's view. A record's `grounding` field says which mentions
matched (and which box), which name nothing in view (hallucinated), which cannot be checked against
nuScenes boxes (traffic lights, signs), and which boxes a careful driver would name but the text does not
(missed: in the ego's path within 30 m, or entering it within 3 s). The rules are fixed and documented in
docs/grounding.md; every threshold is a constant below.

    g = record_grounding(ds, frame, motion, {"scene_description": text, ...}, uses_images=True)
    g["mentions"][0]["status"]       # "matched" | "hallucinated" | "unverifiable"
    grounding_columns(records)       # a table row's hallucination and miss rates
"""
from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from openemma.data import Dataset, EgoMotion
from openemma.data.frame import Box3D, Frame
from openemma.data.future_boxes import future_boxes

GROUNDED_STAGES = ("scene_description", "critical_objects")  # the stage-1 answers read for objects
DISTANCE_TOLERANCE_M = 5.0  # a stated distance fits a box within max(this, the fraction below of it)
DISTANCE_TOLERANCE_FRACTION = 0.3
SIDE_OFFSET_M = 1.0  # "left" / "right": the box centre this far left (right) of the ego's x axis
AHEAD_OFFSET_M = 5.25  # "ahead": within this of the ego's x axis (the ego lane and one each side) ...
AHEAD_BEARING_DEG = 15.0  # ... or within this bearing of straight ahead
LANE_HALF_WIDTH_M = 1.75  # lanes are taken as 3.5 m wide, measured from the ego's path
LANE_SLACK_M = 0.5
PATH_HALF_WIDTH_M = 1.5  # a box is in the ego's path when its near side is within this of the path (ego half width + margin)
MUST_NAME_AHEAD_M = 30.0  # a box in the path this far ahead (along it) must be named
ENTERING_WITHIN_S = 3.0  # a moving box that enters the path within this time must be named
MOVING_MPS = 1.0  # ground speed above which a box is moving
PARKED_MPS = 0.5  # "parked" / "stationary": ground speed under this
ONCOMING_MPS = -1.0  # "oncoming": velocity along the ego's x under this
MUST_NAME_VISIBILITY_PCT = 40  # boxes less visible than this (nuScenes' visibility token) need not be named
IN_VIEW_MIN_DEPTH_M = 0.5  # a corner in view: at least this far in front of the camera


@dataclass(frozen=True)
class Kind:
    """What a word names: a label and the nuScenes category prefixes it stands for (none: not a box)."""
    label: str
    prefixes: tuple[str, ...]


_VEHICLE = Kind("vehicle", ("vehicle.",))
_CAR = Kind("car", ("vehicle.car", "vehicle.emergency."))
_PEDESTRIAN = Kind("pedestrian", ("human.pedestrian.",))
TRAFFIC_CONTROL = Kind("traffic light", ())  # not a nuScenes box: unverifiable

# (pattern of words, kind), longest phrases first: the first pattern that matches at a place wins.
VOCABULARY: tuple[tuple[str, Kind], ...] = (
    (r"police officers?|traffic police(?:m[ae]n)?", Kind("police officer", ("human.pedestrian.police_officer",))),
    (r"construction workers?|road workers?|workers?", Kind("construction worker",
                                                          ("human.pedestrian.construction_worker",))),
    (r"police cars?|police vehicles?|patrol cars?", Kind("police car", ("vehicle.emergency.police",))),
    (r"ambulances?", Kind("ambulance", ("vehicle.emergency.ambulance",))),
    (r"construction vehicles?|excavators?|bulldozers?|diggers?|cranes?",
     Kind("construction vehicle", ("vehicle.construction",))),
    (r"traffic cones?|cones?|pylons?", Kind("traffic cone", ("movable_object.trafficcone",))),
    (r"jersey barriers?|barriers?|barricades?", Kind("barrier", ("movable_object.barrier",))),
    (r"bicycle racks?|bike racks?", Kind("bicycle rack", ("static_object.bicycle_rack",))),
    (r"traffic lights?|traffic signals?|stop ?lights?|signal lights?|red lights?|green lights?|amber lights?|"
     r"yellow lights?|stop signs?|yield signs?|traffic signs?|road signs?", TRAFFIC_CONTROL),
    (r"pickup trucks?|pickups?", _CAR),
    (r"buses|bus", Kind("bus", ("vehicle.bus.",))),
    (r"semi-trucks?|trucks?|lorry|lorries|box trucks?", Kind("truck", ("vehicle.truck", "vehicle.trailer"))),
    (r"trailers?", Kind("trailer", ("vehicle.trailer",))),
    (r"motorcycles?|motorbikes?|motorcyclists?|mopeds?|scooters?",
     Kind("motorcycle", ("vehicle.motorcycle", "human.pedestrian.personal_mobility"))),
    (r"bicyclists?|cyclists?|bicycles?|bikes?|bikers?", Kind("cyclist", ("vehicle.bicycle",))),
    (r"pedestrians?|people|persons?|walkers?|jogg?ers?|children|child|kids?|men|man|women|woman|strollers?|"
     r"wheelchairs?", _PEDESTRIAN),
    (r"animals?|dogs?|deer", Kind("animal", ("animal",))),
    (r"debris", Kind("debris", ("movable_object.debris",))),
    (r"cars?|sedans?|suvs?|vans?|taxis?|cabs?|automobiles?", _CAR),
    (r"vehicles?", _VEHICLE),
)
_OBJECT = re.compile(r"\b(?:" + "|".join(f"(?P<k{i}>{p})" for i, (p, _) in enumerate(VOCABULARY)) + r")\b", re.I)
# a word followed by one of these names a place, not an object ("bus lane", "pedestrian crossing", "car park")
_PLACE_AFTER = re.compile(r"\s*(?:lanes?|stops?|crossings?(?!\s+(?:the|a|an|from|into|towards?|over)\b)|"
                          r"crosswalks?|paths?|park|routes?|racks?|signals?|lights?|zones?|bays?)\b", re.I)
_EGO_BEFORE = re.compile(r"\b(?:ego|our|my|own)\s+$", re.I)  # "our car", "the ego vehicle": the ego itself
_NEGATION = re.compile(r"\b(?:no|not|without|nor|none|neither|zero|free of|absence of|lack of)\b", re.I)
NEGATION_WORDS_BEFORE = 4  # a negation this many words before an object word, in its clause, negates it
_CLAUSE_END = re.compile(r"[.,;:!?\n]|\bbut\b", re.I)
_SENTENCE_END = re.compile(r"[.;!?\n]+(?=\s|$)|\n")

_NOT_A_SIDE = re.compile(r"\b(?:turn\w*|curv\w*|bend\w*|merg\w*|veer\w*|steer\w*|head\w*|go\w*)\s+"
                         r"(?:to\s+(?:the\s+)?)?(?:left|right)\b|\b(?:left|right)[- ](?:hand\s+)?(?:turns?|curves?|bends?)\b",
                         re.I)
QUALIFIERS: tuple[tuple[str, str, str], ...] = (  # (what, value, pattern)
    ("lane", "ego", r"\b(?:in|within)\s+(?:my|our|the\s+ego(?:'s)?|the\s+same|the\s+current|this|the\s+ego\s+vehicle's)"
                    r"\s+lane\b|\blead(?:ing)?\b|\bin\s+front\s+of\s+(?:us|me|the\s+ego(?:\s+vehicle)?)\b"),
    ("lane", "adjacent", r"\b(?:adjacent|neighbou?ring|next|other|left|right)\s+lanes?\b"),
    ("side", "left", r"\b(?:on|to|at)\s+(?:the\s+|our\s+|my\s+)?left\b|\bleft[- ](?:side|hand\s+side|lane|shoulder|"
                     r"curb|kerb)\b"),
    ("side", "right", r"\b(?:on|to|at)\s+(?:the\s+|our\s+|my\s+)?right\b|\bright[- ](?:side|hand\s+side|lane|"
                      r"shoulder|curb|kerb)\b"),
    ("side", "ahead", r"\bahead\b|\bin\s+front\b|\bfront\b|\blead(?:ing)?\b"),
    ("side", "behind", r"\bbehind\b|\bto\s+the\s+rear\b"),
    ("motion", "oncoming", r"\boncoming\b"),
    ("motion", "parked", r"\bparked\b|\bstationary\b"),
)
_QUALIFIERS = [(what, value, re.compile(p, re.I)) for what, value, p in QUALIFIERS]
_DISTANCE = re.compile(r"(?<![\w.])(\d{1,3}(?:\.\d+)?)(?:\s*(?:-|–|to)\s*(\d{1,3}(?:\.\d+)?))?\s*"
                       r"(?:m|meters?|metres?)(?![\w/])(?!\s*(?:/|per\b))", re.I)


@dataclass(frozen=True)
class Mention:
    """An object a stage's text names: where (characters `start`..`end` of that stage's text), what, and the
    side, distance (m), lane and motion the text gives with it (None where it gives none)."""
    stage: str
    start: int
    end: int
    text: str
    kind: str
    prefixes: tuple[str, ...]
    plural: bool
    side: str | None = None  # left | right | ahead | behind
    distance_m: float | None = None
    lane: str | None = None  # ego | adjacent
    motion: str | None = None  # oncoming | parked


_PLURAL_WORDS = frozenset({"people", "children", "men", "women", "lorries", "debris", "deer"})


def is_plural(word: str) -> bool:
    """Whether an object word is plural ("cars", "buses", "people"; not "bus")."""
    w = word.lower()
    return w in _PLURAL_WORDS or w.endswith("s") and not w.endswith(("us", "ss"))


def _negated(text: str, start: int) -> bool:
    """Whether a negation stands within NEGATION_WORDS_BEFORE words before `start`, in the same clause."""
    before = text[:start]
    ends = list(_CLAUSE_END.finditer(before))
    clause = before[ends[-1].end():] if ends else before
    words = clause.split()[-NEGATION_WORDS_BEFORE:]
    return bool(_NEGATION.search(" ".join(words)))


def find_mentions(text: str, stage: str = "") -> list[Mention]:
    """The objects `text` names, in order, each with the qualifiers of its sentence that are nearer to it than
    to any other object there (an object in the qualifier's own clause, between commas, first). Negated ("no pedestrians"), the ego itself ("our car") and places ("bus lane",
    "pedestrian crossing") are not mentions."""
    out: list[Mention] = []
    for m in _OBJECT.finditer(text):
        i = next(int(k[1:]) for k, v in m.groupdict().items() if v is not None)
        word = m.group(0)
        plural = is_plural(word)
        if _PLACE_AFTER.match(text, m.end()) and not plural or _EGO_BEFORE.search(text[:m.start()]) \
                or _negated(text, m.start()):
            continue
        kind = VOCABULARY[i][1]
        out.append(Mention(stage, m.start(), m.end(), word, kind.label, kind.prefixes, plural))
    if not out:
        return out
    sentence_of, clause_of = _part_index(text, _SENTENCE_END), _part_index(text, _CLAUSE_END)
    blocked = [(b.start(), b.end()) for b in _NOT_A_SIDE.finditer(text)]
    found: list[tuple[str, object, int, int]] = []  # (what, value, start, end)
    for what, value, pattern in _QUALIFIERS:
        for q in pattern.finditer(text):
            if what == "side" and any(a <= q.start() < b for a, b in blocked):
                continue
            found.append((what, value, q.start(), q.end()))
    for d in _DISTANCE.finditer(text):
        lo, hi = float(d.group(1)), float(d.group(2) or d.group(1))
        found.append(("distance_m", (lo + hi) / 2, d.start(), d.end()))
    chosen: dict[tuple[int, str], tuple[int, object]] = {}  # (mention, what) -> (gap, value): the nearest wins
    for what, value, start, end in sorted(found, key=lambda f: (f[2], f[0])):
        same = [n for n, mn in enumerate(out) if sentence_of(mn.start) == sentence_of(start)
                and not (mn.start <= start < mn.end)]
        same = [n for n in same if clause_of(out[n].start) == clause_of(start)] or same  # its own clause first
        if not same:
            continue
        gaps = [(max(out[n].start - end, start - out[n].end, 0), n) for n in same]
        gap, n = min(gaps)  # ties: the earlier mention
        if (n, what) not in chosen or gap < chosen[(n, what)][0]:
            chosen[(n, what)] = (gap, value)
    return [Mention(**{**asdict(mn), **{what: v for (n, what), (_, v) in chosen.items() if n == i}})
            for i, mn in enumerate(out)]


def _part_index(text: str, separator: re.Pattern):
    """position -> the index of its part of `text` (a sentence, a clause) between separators."""
    ends = [m.end() for m in separator.finditer(text)]
    return lambda pos: int(np.searchsorted(ends, pos, side="right"))


# --- the boxes ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BoxFacts:
    """What the rules need of one ground-truth box of the keyframe, in its ego frame (metres, m/s)."""
    token: str
    category: str
    x_m: float
    y_m: float
    distance_m: float  # horizontal, from the front camera
    bearing_deg: float  # from straight ahead, left positive
    path_s_m: float  # along the ego's path (0: behind its start)
    path_lateral_m: float  # from the ego's path, unsigned
    half_width_m: float
    velocity_x_mps: float
    speed_mps: float
    in_view: bool  # some corner projects into CAM_FRONT's image
    visible: bool  # at least MUST_NAME_VISIBILITY_PCT % visible (or unknown)
    entering_path: bool  # moving, and in the path ahead of the ego within ENTERING_WITHIN_S

    @property
    def in_path(self) -> bool:
        return 0.0 < self.path_s_m <= MUST_NAME_AHEAD_M and self.path_lateral_m - self.half_width_m <= PATH_HALF_WIDTH_M

    @property
    def must_name(self) -> str | None:
        """Why a careful driver names it ("in path", "entering path"), None where no one must."""
        if not (self.in_view and self.visible):
            return None
        return "in path" if self.in_path else "entering path" if self.entering_path else None


class EgoPath:
    """The ego's logged path in the keyframe's ego frame: the origin, the future positions, then straight on
    along the last heading; points are located on it by arc length and distance."""

    EXTENSION_M = 60.0

    def __init__(self, future_xy, last_heading_rad: float | None):
        pts = np.vstack([np.zeros((1, 2)), np.asarray(future_xy, float).reshape(-1, 2)])
        h = 0.0 if last_heading_rad is None else float(last_heading_rad)
        self.points = np.vstack([pts, pts[-1] + self.EXTENSION_M * np.array([math.cos(h), math.sin(h)])])
        seg = np.diff(self.points, axis=0)
        self.seg, self.seg_len = seg, np.linalg.norm(seg, axis=1)
        self.s_at = np.concatenate([[0.0], np.cumsum(self.seg_len)])  # arc length at each point

    def locate(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """(arc length, unsigned distance) of each (N, 2) point's nearest place on the path; 0 arc length for a
        point beside or behind its start."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        keep = self.seg_len > 1e-6
        a, d, L, s0 = self.points[:-1][keep], self.seg[keep], self.seg_len[keep], self.s_at[:-1][keep]
        t = np.clip(np.einsum("nkj,kj->nk", xy[:, None, :] - a[None], d) / (L ** 2), 0.0, 1.0)
        near = a[None] + t[..., None] * d[None]
        dist = np.linalg.norm(xy[:, None, :] - near, axis=2)
        k = np.argmin(dist, axis=1)
        rows = np.arange(len(xy))
        return s0[k] + t[rows, k] * L[k], dist[rows, k]


def _in_view(frame: Frame, box: Box3D) -> bool:
    """Whether some corner of the box projects into CAM_FRONT's image, in front of the camera."""
    T_cam_ego = frame.T_cam_ego
    corners_cam = box.corners() @ T_cam_ego[:3, :3].T + T_cam_ego[:3, 3]
    depth = corners_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = corners_cam @ np.asarray(frame.K, float).T
        uv = uvw[:, :2] / uvw[:, 2:3]
    w, h = frame.image_size_wh
    ok = (depth > IN_VIEW_MIN_DEPTH_M) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    return bool(ok.any())


def box_facts(frame: Frame, motion: EgoMotion, future_by_instance: Mapping[str, Sequence[tuple[int, np.ndarray]]]
              | None = None) -> list[BoxFacts]:
    """The facts of each of the frame's ground-truth boxes. `future_by_instance`: instance token -> [(step,
    centre xy in this keyframe's ego frame)] of its boxes at the next keyframes up to ENTERING_WITHIN_S (what
    tells a box that enters the path)."""
    heading = float(motion.future_heading_rad[-1]) if len(motion.future_xy) else None
    path = EgoPath(motion.future_xy, heading)
    boxes = frame.gt_boxes
    if not boxes:
        return []
    centers = np.array([b.center[:2] for b in boxes], float)
    s, lat = path.locate(centers)
    cam_xy = frame.T_ego_cam[:2, 3]
    out = []
    for b, c, s_b, lat_b in zip(boxes, centers, s.tolist(), lat.tolist()):
        v = np.asarray(b.velocity_xy_mps, float)
        future = list((future_by_instance or {}).get(b.instance_token, ()))
        if not np.all(np.isfinite(v)):  # no annotated velocity: from its next box
            v = (future[0][1] - c) / (0.5 * future[0][0]) if future else np.zeros(2)
        speed = float(np.hypot(*v))
        entering = False
        if speed >= MOVING_MPS and future:
            fs, flat = path.locate(np.array([p for _, p in future]))
            ego_s = path.s_at[np.minimum([k for k, _ in future], len(path.s_at) - 2)]
            ahead = fs - ego_s
            entering = bool(np.any((ahead > 0) & (ahead <= MUST_NAME_AHEAD_M)
                                   & (flat - b.wlh[0] / 2 <= PATH_HALF_WIDTH_M)))
        rel = c - cam_xy
        out.append(BoxFacts(b.token, b.category, float(c[0]), float(c[1]), float(np.hypot(*rel)),
                            math.degrees(math.atan2(rel[1], rel[0])), float(s_b), float(lat_b), float(b.wlh[0] / 2),
                            float(v[0]), speed, _in_view(frame, b), b.visible_at_least(MUST_NAME_VISIBILITY_PCT),
                            entering))
    return out


# --- the rules ------------------------------------------------------------------------------------
def distance_fits(stated_m: float, actual_m: float) -> bool:
    """Whether a stated distance fits a box's: within max(5 m, 30 % of the stated distance)."""
    return abs(actual_m - stated_m) <= max(DISTANCE_TOLERANCE_M, DISTANCE_TOLERANCE_FRACTION * stated_m)


def fits(mention: Mention, box: BoxFacts) -> bool:
    """Whether a box in view is one the mention may mean: its category, and every qualifier the text gives."""
    if not box.in_view or not box.category.startswith(mention.prefixes):
        return False
    if mention.side == "left" and not box.y_m > SIDE_OFFSET_M:
        return False
    if mention.side == "right" and not box.y_m < -SIDE_OFFSET_M:
        return False
    if mention.side == "ahead" and not (abs(box.y_m) <= AHEAD_OFFSET_M or abs(box.bearing_deg) <= AHEAD_BEARING_DEG):
        return False
    if mention.distance_m is not None and not distance_fits(mention.distance_m, box.distance_m):
        return False
    if mention.lane == "ego" and not box.path_lateral_m <= LANE_HALF_WIDTH_M + LANE_SLACK_M:
        return False
    if mention.lane == "adjacent" and not (LANE_HALF_WIDTH_M - LANE_SLACK_M <= box.path_lateral_m
                                           <= 3 * LANE_HALF_WIDTH_M + LANE_SLACK_M):
        return False
    if mention.motion == "oncoming" and not box.velocity_x_mps < ONCOMING_MPS:
        return False
    if mention.motion == "parked" and not box.speed_mps < PARKED_MPS:
        return False
    return True


def _status(mention: Mention) -> str | None:
    """"unverifiable" for what no box in front can show (traffic lights and signs, objects behind)."""
    return "unverifiable" if not mention.prefixes or mention.side == "behind" else None


def ground(stage_texts: Mapping[str, str], boxes: Sequence[BoxFacts]) -> dict:
    """The record's `grounding` from the grounded stages' texts and the keyframe's box facts.

    Each mention: matched (the boxes that fit it: the nearest to the stated distance, else the nearest, for
    a singular word; every one that fits for a plural), hallucinated (none fits) or unverifiable. Each
    mention is matched on its own (two mentions may name one box). Missed: the boxes that must be named
    (`BoxFacts.must_name`) and that no mention matched."""
    mentions = []
    named: set[str] = set()
    for stage in GROUNDED_STAGES:
        for mn in find_mentions(stage_texts.get(stage) or "", stage):
            status, tokens = _status(mn), []
            if status is None:
                fitting = [b for b in boxes if fits(mn, b)]
                if fitting and not mn.plural:
                    target = mn.distance_m
                    fitting = [min(fitting, key=lambda b: (abs(b.distance_m - target) if target is not None
                                                           else b.distance_m, b.token))]
                tokens = [b.token for b in fitting]
                status = "matched" if tokens else "hallucinated"
                named.update(tokens)
            mentions.append({**{k: v for k, v in asdict(mn).items() if k != "prefixes"}, "status": status,
                             "box_tokens": tokens})
    must = [(b, b.must_name) for b in boxes if b.must_name]
    missed = [{"token": b.token, "category": b.category, "distance_m": round(b.distance_m, 2), "why": why}
              for b, why in must if b.token not in named]
    count = {s: sum(1 for m in mentions if m["status"] == s) for s in ("matched", "hallucinated", "unverifiable")}
    return {"computable": True, "stages": [s for s in GROUNDED_STAGES if stage_texts.get(s)],
            "mentions": mentions, "n_matched": count["matched"], "n_hallucinated": count["hallucinated"],
            "n_unverifiable": count["unverifiable"], "must_name": [b.token for b, _ in must], "missed": missed,
            "n_must_name": len(must), "n_missed": len(missed)}


def not_computable(why: str) -> dict:
    """The `grounding` of a record the rules cannot judge, and why."""
    return {"computable": False, "why": why}


def future_by_instance(ds: Dataset, sample_token: str) -> dict[str, list[tuple[int, np.ndarray]]]:
    """Instance token -> [(step, centre xy)] of its annotated boxes at the next keyframes up to
    ENTERING_WITHIN_S, in this keyframe's ego frame."""
    fb = future_boxes(ds, sample_token)
    out: dict[str, list[tuple[int, np.ndarray]]] = {}
    for step, boxes in enumerate(fb.boxes, start=1):
        if step > len(fb.t_s) or fb.t_s[step - 1] > ENTERING_WITHIN_S + 1e-6:
            break
        for b in boxes:
            out.setdefault(b.instance_token, []).append((step, np.asarray(b.center[:2], float)))
    return out


def record_grounding(ds: Dataset, frame: Frame, motion: EgoMotion, stage_texts: Mapping[str, str],
                     uses_images: bool = True) -> dict:
    """A planned keyframe's `grounding` field: `ground` of its stage texts against its boxes, or why not
    (a backbone that reads no image, no grounded stage, a scene without annotations: a test split)."""
    if not uses_images:
        return not_computable("the backbone reads no image")
    if not any(stage_texts.get(s) for s in GROUNDED_STAGES):
        return not_computable("no scene description or critical objects answer")
    if not frame.gt_boxes and not _scene_annotated(ds, frame.scene_name):
        return not_computable("the scene has no annotations (a test split)")
    return ground(stage_texts, box_facts(frame, motion, future_by_instance(ds, frame.sample_token)))


def _scene_annotated(ds: Dataset, scene_name: str) -> bool:
    n = len(ds.sample_tokens(scene_name))
    return len(ds.annotations(scene_name, range(0, n), np.eye(4)).rows) > 0


# --- reading records and table columns ------------------------------------------------------------
NOT_COMPUTED = "not computed (a record made before grounding, or imported)"


def grounding_of(record) -> dict:
    """A record's `grounding` as stored (kept in `extra`: the field is new), checked enough to be counted;
    not computable, and why, where it has none or a malformed one."""
    g = (getattr(record, "extra", None) or {}).get("grounding")
    if not isinstance(g, dict):
        return not_computable(NOT_COMPUTED)
    if not g.get("computable"):
        return not_computable(g["why"] if isinstance(g.get("why"), str) else NOT_COMPUTED)
    counts = ("n_matched", "n_hallucinated", "n_unverifiable", "n_must_name", "n_missed")
    if not all(type(g.get(k)) is int and g[k] >= 0 for k in counts) or not isinstance(g.get("mentions"), list) \
            or not isinstance(g.get("missed"), list):
        return not_computable("a malformed grounding field")
    return g


def grounding_columns(records) -> dict:
    """A table row's grounding columns: hallucination rate (hallucinated / checkable mentions) and miss rate
    (missed / boxes that must be named), pooled over the records whose grounding was computable (None
    where there is nothing to divide), with their counts."""
    gs = [g for g in (grounding_of(r) for r in records) if g["computable"]]
    n = {k: sum(g[k] for g in gs) for k in ("n_matched", "n_hallucinated", "n_unverifiable", "n_must_name", "n_missed")}
    checked = n["n_matched"] + n["n_hallucinated"]
    return {"n_grounding_records": len(gs), "n_mentions_checked": checked,
            "n_mentions_hallucinated": n["n_hallucinated"], "n_mentions_unverifiable": n["n_unverifiable"],
            "hallucination_rate": n["n_hallucinated"] / checked if checked else None,
            "n_boxes_must_name": n["n_must_name"], "n_boxes_missed": n["n_missed"],
            "grounding_miss_rate": n["n_missed"] / n["n_must_name"] if n["n_must_name"] else None}


def _rate_cell(rate, part: int, whole: int) -> str:
    """"12.5% (3/24)"; "–" where there is nothing to divide."""
    return "–" if rate is None else f"{100 * rate:.1f}% ({part}/{whole})"


def grounding_table(rows: Sequence[Mapping], names) -> list[str]:
    """summary.md's grounded-reasoning table: one line per experiment (the first convention's rows;
    `names(row)`: the cells naming it), and how to read it."""
    conv = rows[0]["convention"] if rows else None
    out = ["### Grounded reasoning (the scene description and critical objects against the boxes in CAM_FRONT)", "",
           "| Method | Backbone | Prompts | Settings | Hallucination rate | Miss rate | Unverifiable | Records |",
           "|---" * 8 + "|"]
    for r in rows:
        if r["convention"] != conv:
            continue
        cells = [_rate_cell(r.get("hallucination_rate"), r.get("n_mentions_hallucinated", 0),
                            r.get("n_mentions_checked", 0)),
                 _rate_cell(r.get("grounding_miss_rate"), r.get("n_boxes_missed", 0), r.get("n_boxes_must_name", 0)),
                 str(r.get("n_mentions_unverifiable", 0)), str(r.get("n_grounding_records", 0))]
        out.append(f"| {' | '.join(names(r))} | " + " | ".join(cells) + " |")
    return out + ["", "Hallucination rate: mentions of an object with no such box in view (class, side, distance within "
                  "max(5 m, 30 %), lane) over the mentions checked; miss rate: boxes in the ego's path within 30 m or "
                  "entering it within 3 s that the text does not name, over all such boxes; unverifiable: mentions "
                  "no box can confirm (traffic lights, signs, objects behind). Records: those whose grounding was "
                  "computable (not: a backbone that reads no image, no reasoning stage, no annotations, imported "
                  "runs). Rules: docs/grounding.md.", ""]


# --- marks: the checked mentions of a record, as the inspector, the recorder and the report show them ----
@dataclass(frozen=True)
class MentionMark:
    """One checked mention of a stage text (a record's `grounding`): its span in the stage's text, status
    (matched | hallucinated | unverifiable), number among the matched (None: not matched) and its boxes."""
    stage: str
    start: int
    end: int
    status: str
    number: int | None
    box_tokens: tuple[str, ...]
    kind: str


MENTION_STATUSES = ("matched", "hallucinated", "unverifiable")


def mention_marks(grounding: Mapping, texts: Mapping[str, str]) -> dict[str, list[MentionMark]]:
    """Per grounded stage, the marks of the mentions whose span holds their words in `texts` (the record's
    stage outputs; a record edited by hand may not), in text order and not overlapping; matched mentions
    with a box numbered 1, 2, ... over the stages, as the inspector's Grounding tab numbers them."""
    out: dict[str, list[MentionMark]] = {}
    number = 0
    mentions = [m for m in (grounding.get("mentions") or ()) if isinstance(m, dict)]
    for stage in GROUNDED_STAGES:
        text = texts.get(stage) or ""
        spans = sorted((m["start"], m["end"], m) for m in mentions if m.get("stage") == stage
                       and type(m.get("start")) is int and type(m.get("end")) is int
                       and 0 <= m["start"] < m["end"] <= len(text) and text[m["start"]:m["end"]] == m.get("text"))
        marks, end_of_last = [], -1
        for start, end, m in spans:
            if start < end_of_last:
                continue
            status = m.get("status") if m.get("status") in MENTION_STATUSES else "unverifiable"
            tokens = tuple(t for t in (m.get("box_tokens") or ()) if isinstance(t, str))
            numbered = status == "matched" and bool(tokens)
            number += numbered
            marks.append(MentionMark(stage, start, end, status, number if numbered else None, tokens,
                                     str(m.get("kind") or "")))
            end_of_last = end
        if marks:
            out[stage] = marks
    return out
