"""Pick a backbone of the registry, set its options, load it; see what is loaded and the memory used."""
from __future__ import annotations

import html
import threading
import time
from typing import Callable

import viser

from openemma.backbones import list_backbones

from ..backbone_manager import BackboneManager, memory_text

# Which option fields each backend takes (field -> the backend's keyword).
FIELDS = {
    "kinematic": (),
    "transformers": ("model", "dtype", "quantization", "max_new_tokens"),
    "openai-compatible": ("model", "base_url", "api_key_env", "max_new_tokens"),
}


class BackbonePanel:
    def __init__(self, gui: viser.GuiApi, manager: BackboneManager, notify: Callable[[str, str, bool], None]):
        self.manager, self.notify = manager, notify
        self.infos = {b.display_name: b for b in list_backbones()}
        current = next(b for b in self.infos.values() if b.key == manager.current.key)
        self.choice = gui.add_dropdown("Backbone", list(self.infos), initial_value=current.display_name)
        self.needs = gui.add_markdown("")
        self.fields = {
            "model": gui.add_text("Model (hub id or dir)", ""),
            "base_url": gui.add_text("Base URL", "", hint="e.g. http://127.0.0.1:8000/v1 for vLLM"),
            "api_key_env": gui.add_text("API key env var", "OPENAI_API_KEY",
                                        hint="the NAME of an environment variable of the server; the key never "
                                             "reaches this page"),
            "dtype": gui.add_dropdown("dtype", ["auto", "bfloat16", "float16", "float32"], initial_value="auto"),
            "quantization": gui.add_dropdown("Quantization", ["none", "4bit", "8bit"], initial_value="none"),
            "max_new_tokens": gui.add_number("Max new tokens", 1024, min=16, max=8192, step=16),
        }
        self.temperature = gui.add_number("Temperature", 0.0, min=0.0, max=2.0, step=0.05,
                                          hint="of every request; 0 = greedy decoding (applies to the next run)")
        self.load = gui.add_button("Load backbone", icon=viser.Icon.DOWNLOAD)
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.status = gui.add_markdown("")
        self.choice.on_update(lambda _: self._show_fields())
        self.load.on_click(lambda _: self._start_load())
        self._show_fields()
        self.refresh()

    @property
    def info(self):
        return self.infos[self.choice.value]

    def _show_fields(self) -> None:
        info = self.info
        wanted = FIELDS[info.backend]
        for name, handle in self.fields.items():
            handle.visible = name in wanted
        self.fields["model"].value = str(info.defaults.get("model", ""))
        gpu = f" · about {info.gpu_memory_gb:.0f} GB GPU memory in bf16" if info.gpu_memory_gb else ""
        self.needs.content = f"<small>Needs: {html.escape(info.needs)}{gpu}</small>"

    def options(self) -> dict:
        opts = {}
        for name in FIELDS[self.info.backend]:
            value = self.fields[name].value
            if name == "quantization":
                value = None if value == "none" else value
                if value is None:
                    continue
            if name == "max_new_tokens":
                value = int(value)
            if isinstance(value, str):
                value = value.strip()
                if not value:
                    continue
            opts[name] = value
        return opts

    def _start_load(self) -> None:
        key, opts = self.info.key, self.options()
        self.progress.visible = True
        self.load.disabled = True
        threading.Thread(target=self._load, args=(key, opts), daemon=True, name="load-backbone").start()

    def _load(self, key: str, opts: dict) -> None:
        t0 = time.perf_counter()
        try:
            loaded = self.manager.load(key, **opts)
            self.notify("Backbone loaded", f"{loaded.label} in {time.perf_counter() - t0:.1f} s", False)
        except Exception as exc:  # noqa: BLE001 - any load failure is shown, the old backbone stays
            self.notify(f"Could not load {self.info.display_name}",
                        f"{type(exc).__name__}: {exc}\nStill using {self.manager.current.label}.", True)
        finally:
            self.progress.visible = False
            self.load.disabled = False
            self.refresh()

    def refresh(self) -> None:
        cur = self.manager.current
        loading = f"  \n⏳ loading **{self.manager.loading}** …" if self.manager.loading else ""
        self.status.content = f"**Loaded:** {cur.label} (`{cur.key}`) · {memory_text()}{loading}"
