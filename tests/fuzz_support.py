"""Shared pieces of the fuzz tests: the example budget, the crash corpus, call counting.

The budget: each fuzz test names its share of the bounded run inside
`make test`; ``HYTAQ_FUZZ_EXAMPLES=N`` (what `make test-fuzz` and
`tools/fuzz.py` set) gives every test N examples instead.

The corpus: ``tests/fuzz_corpus/<target>/`` holds inputs that are replayed
by `tests/test_fuzz_corpus.py` through the same checks as the fuzzed
ones. With ``HYTAQ_FUZZ_RECORD=1`` an input that fails a check is written
there as ``crash-<test>.<ext>`` (hypothesis replays its shrunk example
last, so the file ends up holding the smallest failing input): rename it
to say what it found and commit it with the fix.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

from hypothesis import HealthCheck, settings

CORPUS_DIR = Path(__file__).parent / "fuzz_corpus"
_EXAMPLES = os.environ.get("HYTAQ_FUZZ_EXAMPLES")
_RECORD = bool(os.environ.get("HYTAQ_FUZZ_RECORD"))


def fuzz_settings(max_examples: int) -> settings:
    """`max_examples` inside `make test` (or HYTAQ_FUZZ_EXAMPLES), no deadline."""
    return settings(
        max_examples=int(_EXAMPLES) if _EXAMPLES else max_examples,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                               HealthCheck.filter_too_much],
    )


def corpus(target: str) -> list[Path]:
    """The corpus files of `target`, sorted by name."""
    return sorted(p for p in (CORPUS_DIR / target).iterdir() if p.is_file())


@contextmanager
def recorded(target: str, test: str, data: bytes, ext: str = "bin") -> Iterator[None]:
    """Write `data` to the corpus of `target` if the block fails (with HYTAQ_FUZZ_RECORD)."""
    try:
        yield
    except BaseException:
        if _RECORD:
            (CORPUS_DIR / target).mkdir(parents=True, exist_ok=True)
            (CORPUS_DIR / target / f"crash-{test}.{ext}").write_bytes(data)
        raise


@contextmanager
def counted_calls(modules: list[ModuleType], names: list[str]) -> Iterator[dict[str, int]]:
    """Count calls of the functions `names` through each of `modules` (the work done)."""
    counts = dict.fromkeys(names, 0)
    saved: list[tuple[ModuleType, str, Callable[..., object]]] = []

    def wrap(name: str, fn: Callable[..., object]) -> Callable[..., object]:
        def counting(*args: object) -> object:
            counts[name] += 1
            return fn(*args)
        return counting

    for module in modules:
        for name in names:
            if hasattr(module, name):
                fn = getattr(module, name)
                saved.append((module, name, fn))
                setattr(module, name, wrap(name, fn))
    try:
        yield counts
    finally:
        for module, name, fn in saved:
            setattr(module, name, fn)
