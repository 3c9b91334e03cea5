"""Constrained answers for transformers backbones: xgrammar as a logits processor.

The model may reason first, then must write the answer marker and exactly n_future bounded pairs
(`AnswerFormat`). Two grammars per format, compiled once per tokenizer and kept:

- "reason, then answer": free text without a "[", then `Final answer: [` and the pairs. The first "["
  can only open the answer, so once it is written the answer is committed and bounded.
- "answer now": a newline, then the answer. A row that has not committed when its remaining token
  budget is just enough for the longest answer switches to it, so an answer never runs out of tokens
  (a random model would otherwise reason until max_new_tokens).

After the answer only the model's end-of-turn tokens are allowed. xgrammar is imported on first use
(`pip install 'openemma-inspector[grammar]'`).
"""
from __future__ import annotations

import threading

import torch
from transformers import LogitsProcessor

from openemma.backbones.base import AnswerFormat, BackboneError

INSTALL = "pip install 'openemma-inspector[grammar]' (xgrammar)"


def _xgrammar():
    try:
        import xgrammar
    except ImportError as exc:
        raise BackboneError(f"constrained answers (--constrain answer) on transformers backbones need xgrammar: "
                            f"{INSTALL}") from exc
    return xgrammar


def compile_answer_grammars(compiler, fmt: AnswerFormat) -> tuple:
    """(reason-then-answer, answer-now) of `fmt`, compiled by an xgrammar GrammarCompiler."""
    answer = fmt.answer_ebnf()
    return (compiler.compile_grammar(f'root ::= reasoning answer\nreasoning ::= [^\\[]*\n{answer}'),
            compiler.compile_grammar(f'root ::= "\\n" answer\n{answer}'))


class AnswerGrammars:
    """The compiled grammars of one tokenizer, per AnswerFormat (compiled on first use, then kept)."""

    def __init__(self, tokenizer, vocab_size: int, stop_token_ids):
        self._tokenizer, self._vocab_size, self._stop = tokenizer, int(vocab_size), sorted(stop_token_ids)
        self._lock = threading.Lock()
        self._compiler = None
        self._opens_answer: frozenset[int] = frozenset()  # the tokens whose text holds a "["
        self._compiled: dict[AnswerFormat, tuple] = {}

    def _setup(self):
        xgr = _xgrammar()
        info = xgr.TokenizerInfo.from_huggingface(self._tokenizer, vocab_size=self._vocab_size,
                                                  stop_token_ids=self._stop or None)
        self._compiler = xgr.GrammarCompiler(info, max_threads=1)
        self._opens_answer = frozenset(i for i, t in enumerate(info.decoded_vocab) if b"[" in t)

    def get(self, fmt: AnswerFormat) -> tuple:
        """(reason-then-answer grammar, answer-now grammar) for `fmt`."""
        with self._lock:
            if self._compiler is None:
                self._setup()
            if fmt not in self._compiled:
                self._compiled[fmt] = compile_answer_grammars(self._compiler, fmt)
            return self._compiled[fmt]

    def processor(self, fmt: AnswerFormat, max_new_tokens: int) -> "AnswerConstraint":
        """A new logits processor for one `generate` call (it holds that call's matchers)."""
        free, now = self.get(fmt)
        return AnswerConstraint(free, now, self._opens_answer, fmt.max_answer_chars() + 1, max_new_tokens,
                                self._vocab_size)


class AnswerConstraint(LogitsProcessor):
    """Masks every row's logits to what its grammar allows next; see the module's docstring."""

    def __init__(self, free, now, opens_answer: frozenset[int], answer_tokens: int, max_new_tokens: int,
                 vocab_size: int):
        self._xgr = _xgrammar()
        self._free, self._now, self._opens = free, now, opens_answer
        self._answer_tokens, self._max_new, self._vocab = int(answer_tokens), int(max_new_tokens), int(vocab_size)
        self._n_prompt: int | None = None
        self._matchers: list = []
        self._committed: list[bool] = []  # wrote the answer's "[" (or switched to "answer now")
        self._bitmask = None

    def _start(self, input_ids: torch.Tensor) -> None:
        n = input_ids.shape[0]
        self._n_prompt = input_ids.shape[1]
        self._matchers = [self._xgr.GrammarMatcher(self._free) for _ in range(n)]
        self._committed = [False] * n
        self._bitmask = self._xgr.allocate_token_bitmask(n, self._vocab)

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        if self._n_prompt is None:
            self._start(input_ids)
        else:
            last = input_ids[:, -1].tolist()
            for i, m in enumerate(self._matchers):
                if m.is_terminated():
                    continue  # ended: transformers pads the row
                if not m.accept_token(last[i]):
                    raise BackboneError(f"constrained generation: token {last[i]} is outside the answer grammar "
                                        f"(another logits processor or generate option overrode its mask)")
                if not self._committed[i] and last[i] in self._opens:
                    self._committed[i] = True
        remaining = self._max_new - (input_ids.shape[1] - self._n_prompt)
        for i, m in enumerate(self._matchers):
            if not self._committed[i] and remaining <= self._answer_tokens:
                self._matchers[i] = m = self._xgr.GrammarMatcher(self._now)
                self._committed[i] = True
            if m.is_terminated():
                self._bitmask[i] = -1  # every token allowed; transformers writes padding there
            else:
                m.fill_next_token_bitmask(self._bitmask, i)
        if scores.device.type == "cuda":
            self._xgr.apply_token_bitmask_inplace(scores, self._bitmask.to(scores.device),
                                                  vocab_size=self._vocab)
            return scores
        on_cpu = scores if scores.device.type == "cpu" else scores.cpu()
        self._xgr.apply_token_bitmask_inplace(on_cpu, self._bitmask, vocab_size=self._vocab)
        return on_cpu.to(scores.device)
