"""Prompt sets: the default set's content, files, hashes, and the errors a prompt editor meets."""
import hashlib
import json

import pytest
import yaml

from openemma.prompts import LIGHTEMMA_KEYS, PLACEHOLDERS, PROMPT_KEYS, PromptError, PromptSet

VALUES = dict(history="[[5.00, 0.0100]]", detections="none detected", n_future=10, dt_s="0.5", horizon_s="5",
              previous_intent="keep the lane", scene_description="S", critical_objects="C", driving_intent="I")


def test_default_set_covers_the_papers_stages():
    p = PromptSet.default()
    assert list(p.prompts) == list(PROMPT_KEYS)
    scene = p.prompts["scene_description"].lower()
    assert "traffic lights" in scene and "road users" in scene and "lane markings" in scene
    objects = p.prompts["critical_objects"].lower()
    assert "where it is in the image" in objects and "what it is doing" in objects and "why" in objects
    intent = p.prompts["driving_intent"].lower()
    assert all(w in intent for w in ("turn left", "turn right", "slow down", "speed up"))
    assert "{previous_intent}" in p.prompts["driving_intent_update"]
    for key in ("trajectory", "zero_shot"):
        text = p.prompts[key]
        assert "metres per second" in text and "1/metre" in text and "positive when the car turns left" in text
        assert "{history}" in text and "{n_future}" in text and "Final answer:" in text and "reason" in text
    assert all("{" + k + "}" in p.prompts["trajectory"] for k in ("scene_description", "critical_objects",
                                                                   "driving_intent"))
    assert "{scene_description}" not in p.prompts["zero_shot"]


def test_render_fills_placeholders_and_literal_braces():
    p = PromptSet.default()
    text = p.render("trajectory", **VALUES)
    assert "[[5.00, 0.0100]]" in text and "exactly 10 pairs" in text and "{" not in text.replace("[[", "")
    q = p.replace(system="Answer as JSON like {{\"speed\": 1}} in {horizon_s} s.")
    assert q.render("system", **VALUES) == 'Answer as JSON like {"speed": 1} in 5 s.'
    with pytest.raises(PromptError, match=r"no value given for \{horizon_s\}, \{dt_s\}, \{history\}"):
        p.render("trajectory", n_future=10)
    with pytest.raises(PromptError, match="no prompt 'plan'"):
        p.render("plan")
    assert p.placeholders("driving_intent_update") == ["dt_s", "history", "previous_intent"]


def test_values_are_inserted_as_text_never_evaluated():
    p = PromptSet.default().replace(scene_description="{history}")
    evil = "{detections.__class__} {0} __import__('os')"
    assert p.render("scene_description", history=evil) == evil


@pytest.mark.parametrize("text, match", [
    ("Where is {speed}?", r"unknown placeholder \{speed\}. Allowed here: \{history\}"),
    ("{history.__class__.__mro__}", "not a placeholder; placeholders are plain names"),
    ("{history[0]}", "not a placeholder"),
    ("{history:>10}", "not a placeholder"),
    ("{history!r}", "not a placeholder"),
    ("{0}", "not a placeholder"),
    ("{}", "not a placeholder"),
    ("JSON {\"a\": 1", r"lone '\{' at character 5"),
    ("end }", r"lone '\}'"),
    ("Stage 1 says {scene_description}", r"unknown placeholder \{scene_description\}"),
])
def test_bad_placeholders_name_the_prompt_and_list_the_allowed_ones(text, match):
    with pytest.raises(PromptError, match=match) as info:
        PromptSet.default().replace(critical_objects=text)
    assert "'critical_objects'" in str(info.value)


def test_allowed_placeholders_per_prompt():
    for key in PROMPT_KEYS:
        allowed = PLACEHOLDERS[key]
        text = " ".join("{" + n + "}" for n in allowed)
        p = PromptSet.default().replace(**{key: text})
        assert p.placeholders(key) == list(allowed)
    assert "previous_intent" not in PLACEHOLDERS["scene_description"]
    assert set(PLACEHOLDERS["trajectory"]) >= {"history", "scene_description", "critical_objects", "driving_intent",
                                               "n_future", "dt_s", "detections", "previous_intent"}


def test_save_load_round_trip_and_stable_hash(tmp_path):
    p = PromptSet.default()
    path = p.save(tmp_path / "sets" / "mine.yaml")
    text = path.read_text()
    assert "scene_description: |" in text  # readable literal blocks
    q = PromptSet.load(path)
    assert q == p and q.hash == p.hash and q.name == "default" and q.changed_from_default() == []
    canonical = json.dumps(dict(p.prompts), sort_keys=True, ensure_ascii=False, separators=(",", ":"))
    assert p.hash == hashlib.sha256(canonical.encode()).hexdigest()[:12]
    # the same texts written differently (flow style, other name) hash the same
    data = yaml.safe_load(text)
    data["name"] = "renamed"
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(data, default_style='"'))
    r = PromptSet.load(other)
    assert r.hash == p.hash and r == p and r.name == "renamed" and {r: 1}[p] == 1


def test_editing_a_prompt_changes_the_hash_and_is_reported(tmp_path):
    p = PromptSet.default()
    q = p.replace(name="faster", trajectory=p.prompts["trajectory"] + "\nBe brief.")
    assert q != p and q.hash != p.hash and q.changed_from_default() == ["trajectory"]
    assert q.differs_from(p) == ["trajectory"] and p.differs_from(p) == []
    assert PromptSet.load(q.save(tmp_path / "f.yaml")).changed_from_default() == ["trajectory"]
    with pytest.raises(TypeError):
        p.prompts["system"] = "changed"  # sets are immutable: the default cannot be altered by accident


def test_file_errors_say_what_is_wrong(tmp_path):
    with pytest.raises(PromptError, match="prompt file not found"):
        PromptSet.load(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("prompts: [unclosed")
    with pytest.raises(PromptError, match="is not valid YAML"):
        PromptSet.load(bad)
    bad.write_text("- just a list")
    with pytest.raises(PromptError, match="'prompts' mapping"):
        PromptSet.load(bad)
    data = {"name": "x", "prompts": dict(PromptSet.default().prompts)}
    del data["prompts"]["zero_shot"]
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(PromptError, match=r"missing prompts \['zero_shot'\].*PromptSet.default\(\).save"):
        PromptSet.load(bad)
    data["prompts"]["zero_shot"] = 3
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(PromptError, match="'zero_shot' must be text, got int"):
        PromptSet.load(bad)
    data["prompts"]["zero_shot"] = "ok"
    data["prompts"]["stage3"] = "?"
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(PromptError, match=r"bad.yaml: unknown prompt keys \['stage3'\]"):
        PromptSet.load(bad)
    del data["prompts"]["stage3"]
    data["temperature"] = 0.2
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(PromptError, match=r"unknown top-level keys \['temperature'\]"):
        PromptSet.load(bad)
    data.pop("temperature")
    data["prompts"]["zero_shot"] = "Use {speed_history}"
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(PromptError, match=r"bad.yaml: prompt 'zero_shot': unknown placeholder \{speed_history\}"):
        PromptSet.load(bad)


def test_the_lightemma_texts_chain_the_answers_and_ask_for_tuples():
    p = PromptSet.default()
    assert list(PROMPT_KEYS[-3:]) == list(LIGHTEMMA_KEYS)
    assert "{scene_description}" in p.prompts["lightemma_intent"]
    waypoints = p.prompts["lightemma_waypoints"]
    assert "{scene_description}" in waypoints and "{driving_intent}" in waypoints
    assert "driving_intent" not in PLACEHOLDERS["lightemma_intent"]  # call 2 comes before the intent exists
    assert "scene_description" not in PLACEHOLDERS["lightemma_scene"]
    text = p.render("lightemma_waypoints", **{**VALUES, "n_future": 6, "horizon_s": "3"})
    assert "exactly 6 pairs as a Python list of tuples" in text and "m/s" in text and "1/m" in text
    assert text.endswith("Final answer: [(v_1, k_1), (v_2, k_2), ..., (v_6, k_6)]")
    assert "like this: S\n" in text and "What you decided to do: I\n" in text


def test_a_set_saved_before_lightemma_loads_with_the_default_lightemma_texts(tmp_path):
    p = PromptSet.default()
    old = {k: v for k, v in p.prompts.items() if k not in LIGHTEMMA_KEYS}
    old["trajectory"] += "\nBe brief."
    path = tmp_path / "old.yaml"
    path.write_text(yaml.safe_dump({"name": "old", "prompts": old}))
    q = PromptSet.load(path)
    assert q.changed_from_default() == ["trajectory"] and q.prompts["lightemma_scene"] == p.prompts["lightemma_scene"]
    del old["zero_shot"]
    path.write_text(yaml.safe_dump({"name": "old", "prompts": {**old, "lightemma_scene": "x"}}))
    with pytest.raises(PromptError, match=r"missing prompts \['zero_shot', 'lightemma_intent', "
                                          r"'lightemma_waypoints'\]"):
        PromptSet.load(path)
