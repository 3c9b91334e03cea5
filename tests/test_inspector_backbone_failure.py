"""A backbone that fails to load: the picker goes back to what runs, and the page says why in its own terms."""
import pytest
import viser

from inspector.backbone_manager import BackboneManager
from inspector.messages import describe_load_failure, toast_text, whole_sentences
from inspector.offers import ApiServer, Offers
from inspector.panels.backbone_panel import FAILURE_CHARS, BackbonePanel
from openemma.backbones import BACKBONES, ModelNotFound, load_backbone
from tests.browser import free_port

OPENAI = BACKBONES["openai-compatible"].display_name
QWEN = BACKBONES["qwen2-vl-7b"].display_name


@pytest.fixture
def gui():
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield server.gui
    server.stop()


def test_a_failed_load_sets_the_picker_back_to_the_backbone_in_use_with_its_options(gui, chat_server, tmp_path):
    offers = Offers((ApiServer("local", chat_server.url),), hub_cache=False)
    manager = BackboneManager()
    notes: list[tuple[str, str, bool]] = []
    panel = BackbonePanel(gui, manager, offers, client_id=1, notify=lambda *note: notes.append(note))
    panel.choice.value, panel.served_model.value = OPENAI, "served-m"
    panel.fields["max_new_tokens"].value = 64
    panel.load_now("openai-compatible", panel.options())
    assert manager.current.key == "openai-compatible" and not notes[-1][2]

    panel.choice.value = QWEN  # a named model whose weights this machine lacks
    panel.fields["max_new_tokens"].value = 512
    panel.served_model.value = "something else"
    panel.load_now("qwen2-vl-7b", {"cache_dir": str(tmp_path)})
    title, body, error = notes[-1]
    assert error and title == f"Could not load {QWEN}"
    assert panel.choice.value == OPENAI and panel.served_model.value == "served-m"
    assert panel.fields["max_new_tokens"].value == 64 and panel.server.value == f"local ({chat_server.url})"
    assert panel.server.visible and not panel.fields["dtype"].visible and not panel.model.visible
    for text in (body, panel.status.content):
        assert "load_backbone(" not in text and "BackboneError" not in text and "model=" not in text
        assert "Qwen/Qwen2-VL-7B-Instruct is not on this machine" in text and "--model-dir" in text
    assert panel.status.content.rstrip().endswith("--model-dir.</span>")  # whole, not cut mid-sentence
    assert manager.current.key == "openai-compatible" and manager.last_failure.key == "qwen2-vl-7b"


def test_a_missing_model_is_described_with_how_to_get_it_and_a_gated_one_with_its_licence(tmp_path):
    with pytest.raises(ModelNotFound) as info:
        load_backbone("llama-3.2-11b-vision", cache_dir=str(tmp_path))
    text = describe_load_failure(info.value)
    assert "download meta-llama/Llama-3.2-11B-Vision-Instruct --cache-dir" in text
    assert "accept its licence at https://huggingface.co/meta-llama/Llama-3.2-11B-Vision-Instruct" in text
    assert "load_backbone" not in text and "ModelNotFound" not in text


def test_long_messages_are_cut_at_a_sentence_or_a_word_never_inside_one():
    body = "First sentence is here. " * 40 + "Tail"
    short = whole_sentences(body, FAILURE_CHARS)
    assert len(short) <= FAILURE_CHARS and short.endswith("here.")
    one_long = "word " * 300
    cut = whole_sentences(one_long, 100)
    assert cut.endswith("word …") and len(cut) <= 102
    assert toast_text("Short.") == "Short." and toast_text(body).endswith("The full message is under Messages, below Run.")
