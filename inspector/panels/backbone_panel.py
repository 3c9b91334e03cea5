"""Pick a backbone of the registry, set its options, load it; see what is in use and the memory used.

Models and API servers are picked from what the server offers (`inspector.offers`): the page
never names a directory, a URL or an environment variable, and the choices are checked again on
the server when Load is pressed.
"""
from __future__ import annotations

import html
import threading
import time
from typing import Callable

import viser

from openemma.backbones import BACKBONES, list_backbones
from openemma.backbones.registry import GENERIC
from openemma.planner.settings import MAX_NEW_TOKENS_RANGE, TEMPERATURE_RANGE, check_whole_number

from ..backbone_manager import BackboneManager, LoadedBackbone, memory_text
from ..messages import describe_load_failure, whole_sentences
from ..offers import Offers
from ..untrusted import as_markdown

NONE_OFFERED = "(none offered)"
FAILURE_CHARS = 600  # of the failure line under the panel; the whole text is under Messages
# Which option fields each backend takes; the generic backends also pick a model or a server.
FIELDS = {
    "kinematic": (),
    "transformers": ("dtype", "quantization", "max_new_tokens"),
    "openai-compatible": ("max_new_tokens",),
}


class BackbonePanel:
    def __init__(self, gui: viser.GuiApi, manager: BackboneManager, offers: Offers, client_id: int,
                 notify: Callable[[str, str, bool], None]):
        self.manager, self.offers, self.client_id, self.notify = manager, offers, client_id, notify
        self.infos = {b.display_name: b for b in list_backbones()}
        cur = manager.current
        self.choice = gui.add_dropdown("Backbone", list(self.infos), initial_value=BACKBONES[cur.key].display_name)
        self.needs = gui.add_markdown("")
        models = list(offers.models()) or [NONE_OFFERED]
        self.model = gui.add_dropdown("Model", models, initial_value=models[0],
                                      hint="local folders (--model-dir) and models in the Hugging Face cache")
        self.rescan = gui.add_button("Rescan models", icon=viser.Icon.REFRESH, color="gray",
                                     hint="list models added to those folders or the cache since the page opened")
        servers = [s.label for s in offers.api_servers] or [NONE_OFFERED]
        self.server = gui.add_dropdown("Server", servers, initial_value=servers[0],
                                       hint="OpenAI-compatible servers this inspector was started with (--api-server)")
        self.served_model = gui.add_text("Served model name", "", hint="the model name the server knows")
        self.fields = {
            "dtype": gui.add_dropdown("dtype", ["auto", "bfloat16", "float16", "float32"], initial_value="auto"),
            "quantization": gui.add_dropdown("Quantization", ["none", "4bit", "8bit"], initial_value="none"),
            "max_new_tokens": gui.add_number("Max new tokens", 1024, min=MAX_NEW_TOKENS_RANGE[0], max=MAX_NEW_TOKENS_RANGE[1],
                                             step=16),
        }
        self.temperature = gui.add_number("Temperature", 0.0, min=TEMPERATURE_RANGE[0], max=TEMPERATURE_RANGE[1], step=0.05,
                                          hint="of every request; 0 = greedy decoding (applies to the next run)")
        self.load = gui.add_button("Load backbone", icon=viser.Icon.DOWNLOAD)
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.status = gui.add_markdown("")
        self.choice.on_update(lambda _: self._show_fields())
        self.load.on_click(lambda _: self._start_load())
        self.rescan.on_click(lambda _: self._list_models())
        self._fill_from(cur)
        self._show_fields()
        self.refresh()

    @property
    def temperature_value(self) -> float:
        """The decoding temperature of ordinary requests (0: greedy)."""
        return float(self.temperature.value)

    @property
    def info(self):
        return self.infos[self.choice.value]

    def _fill_from(self, loaded: LoadedBackbone) -> None:
        """Start from the backbone in use, so a new tab shows what runs."""
        opts = loaded.options
        if loaded.key == "transformers" and opts.get("model") in self.model.options:
            self.model.value = opts["model"]
        if loaded.key == "openai-compatible":
            self.served_model.value = str(opts.get("model", ""))
            label = self._server_label(opts.get("base_url"))
            if label in self.server.options:
                self.server.value = label
        for name in ("dtype", "quantization"):  # only what the widgets offer (a command line may load others)
            if str(opts.get(name)) in self.fields[name].options:
                self.fields[name].value = str(opts[name])
        low, high = MAX_NEW_TOKENS_RANGE
        if isinstance(opts.get("max_new_tokens"), int) and low <= opts["max_new_tokens"] <= high:
            self.fields["max_new_tokens"].value = opts["max_new_tokens"]

    def _server_label(self, base_url: str | None) -> str | None:
        return next((s.label for s in self.offers.api_servers if s.base_url == base_url), None)

    def _show_fields(self) -> None:
        info = self.info
        wanted = FIELDS[info.backend]
        for name, handle in self.fields.items():
            handle.visible = name in wanted
        self.model.visible = self.rescan.visible = info.key == "transformers"
        if self.model.visible:
            self._list_models()
        self.server.visible = self.served_model.visible = info.key == "openai-compatible"
        gpu = f" · about {info.gpu_memory_gb:.0f} GB GPU memory in bf16" if info.gpu_memory_gb else ""
        self.needs.content = f"<small>Needs: {html.escape(info.needs)}{gpu}</small>"

    def _list_models(self) -> None:
        models = list(self.offers.models()) or [NONE_OFFERED]
        keep = self.model.value if self.model.value in models else models[0]
        self.model.options, self.model.value = models, keep

    def options(self) -> dict:
        """The backend's keyword arguments, resolved on the server; raises NotOffered for a bad pick."""
        info = self.info
        opts: dict = {}
        if info.key == "transformers":
            opts["model"] = self.offers.model(self.model.value)
        elif info.key == "openai-compatible":
            server = self.offers.api_server(self.server.value)
            opts["base_url"], opts["api_key_env"] = server.base_url, server.api_key_env  # None: send no key
            if not self.served_model.value.strip():
                raise ValueError("type the model name the server serves (e.g. Qwen/Qwen2-VL-7B-Instruct)")
            opts["model"] = self.served_model.value.strip()
        for name in FIELDS[info.backend]:
            value = self.fields[name].value
            if name == "quantization" and value == "none":
                continue
            opts[name] = check_whole_number("max new tokens", int(value), MAX_NEW_TOKENS_RANGE) \
                if name == "max_new_tokens" else value
        return opts

    def _start_load(self) -> None:
        try:
            key, opts = self.info.key, self.options()
        except ValueError as exc:
            self.notify(f"Cannot load {self.info.display_name}", str(exc), True)
            return
        self.progress.visible = True
        self.load.disabled = True
        threading.Thread(target=self.load_now, args=(key, opts), daemon=True, name="load-backbone").start()

    def load_now(self, key: str, opts: dict) -> None:
        """Load a backbone here and now (Load runs it in a thread), saying how it went."""
        t0 = time.perf_counter()
        try:
            loaded = self.manager.load(key, by=self.client_id, **opts)
            self.notify("Backbone loaded", f"{loaded.label} in {time.perf_counter() - t0:.1f} s. Runs in every "
                        "browser tab of this inspector use it now.", False)
        except Exception as exc:  # noqa: BLE001 - any load failure is shown, the old backbone stays
            self.notify(f"Could not load {BACKBONES[key].display_name}",
                        f"{describe_load_failure(exc)}\nStill using {self.manager.current.label}.", True)
            self.show_in_use()
        finally:
            self.progress.visible = False
            self.load.disabled = False
            self.refresh()

    def show_in_use(self) -> None:
        """Set the picker and its options back to the backbone in use (after a load that failed), so that
        what the panel shows is what runs."""
        cur = self.manager.current
        self.choice.value = BACKBONES[cur.key].display_name
        self._fill_from(cur)
        self._show_fields()

    def describe(self, loaded: LoadedBackbone) -> str:
        """The backbone in use and its options, as a page user would name them (no variable names)."""
        o = loaded.options
        parts = [BACKBONES[loaded.key].display_name if loaded.key not in GENERIC else loaded.label]
        if loaded.key == "openai-compatible":
            parts.append(f"on {html.escape(self._server_label(o.get('base_url')) or 'the command-line server')}")
        parts += [f"{k} {html.escape(str(o[k]))}" for k in ("dtype", "quantization", "max_new_tokens") if o.get(k)]
        return html.escape(parts[0]) + "".join(f" · {p}" for p in parts[1:])

    def refresh(self) -> None:
        cur, m = self.manager.current, self.manager
        lines = [f"**In use:** {self.describe(cur)} · {memory_text()}"]
        if m.loaded_by not in (None, self.client_id):
            lines.append("<small>loaded from another browser tab; the backbone is shared by every tab</small>")
        if m.loading:
            lines.append(f"⏳ loading **{html.escape(BACKBONES[m.loading].display_name)}** …")
        if m.last_failure is not None:
            lines.append(f"<span style='color:#c62828'>✗ loading {html.escape(BACKBONES[m.last_failure.key].display_name)}"
                         f" failed: {as_markdown(whole_sentences(m.last_failure.message, FAILURE_CHARS))}</span>")
        self.status.content = "  \n".join(lines)
