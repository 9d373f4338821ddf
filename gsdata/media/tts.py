"""Synthetic speech with exact word and phone timings, from the espeak-ng library.

espeak-ng comes from the ``espeakng-loader`` wheel (library and voice data, no system install)
and is driven through ctypes. Synthesis runs in AUDIO_OUTPUT_SYNCHRONOUS mode: the library
calls our callback with 16-bit samples at its native rate (22050 Hz) and a list of events;
WORD events carry the text position of each word and PHONEME events the espeak phoneme
mnemonic, both with an audio position in milliseconds. Those events are the ground truth of
the timings: they are the synthesiser's own schedule, not an estimate.

Timing conventions:
- a phone ends where the next phone starts; the last phone ends at the end of the audio;
- pause phonemes (names starting with ``_``: ``_``, ``_:``, ``_!``, ...) are kept in
  ``Utterance.phones`` and marked by ``PhoneTiming.is_pause``; they never belong to a word;
- a word starts at its WORD event and ends at the end of its last non-pause phone (phones
  belong to the word whose text position they carry), but never after the next word's start;
- espeak speaks some unstressed function words as part of a neighbour ("on the", "was a",
  "for a") and emits one WORD event for both: that ``WordTiming.word`` is the text span it
  covers, e.g. ``"on the"``, so the words of all timings, in order, are the words of the text.

Determinism and re-entrancy: libespeak-ng keeps hidden synthesis state between calls (the
same text spoken twice in one process differs by a few samples and a millisecond of timing,
even after espeak_Terminate + espeak_Initialize). Each call therefore loads the library,
initialises it (about 1 ms), synthesises, terminates it and unloads it with dlclose, so every
call starts from the same state and the same input gives the same bytes. The library has one
global synthesiser, so calls are serialised by a module lock; the ctypes callback object
lives as long as the loaded library. This relies on no other code in the process holding
libespeak-ng open (e.g. ``espeakng_loader.load_library()``), which would keep its state.
"""

from __future__ import annotations

import _ctypes
import ctypes
import math
import re
import threading
from bisect import bisect_right
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
from scipy.signal import resample_poly

# speak_lib.h constants.
_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INITIALIZE_PHONEME_EVENTS = 0x0001
_POS_CHARACTER = 1
_CHARS_UTF8 = 1
_PARAM_RATE = 1
_PARAM_PITCH = 3
_EE_OK = 0
_EVENT_LIST_TERMINATED = 0
_EVENT_WORD = 1
_EVENT_PHONEME = 7
_RATE_RANGE = (80, 450)
_PITCH_RANGE = (0, 100)

_WORD_AT = re.compile(r"\w+(?:['\u2019-]\w+)*'?")


class SpeechSynthesisError(RuntimeError):
    """espeak-ng could not be loaded or refused a request."""


class SpeechInputError(ValueError):
    """A synthesis argument (text, voice, rate, pitch, sample rate) is out of range."""


class _EventId(ctypes.Union):
    _fields_ = [
        ("number", ctypes.c_int),
        ("name", ctypes.c_char_p),
        ("string", ctypes.c_char * 8),
    ]


class _Event(ctypes.Structure):
    """``espeak_EVENT`` of speak_lib.h (40 bytes on LP64)."""

    _fields_ = [
        ("type", ctypes.c_int),
        ("unique_identifier", ctypes.c_uint),
        ("text_position", ctypes.c_int),
        ("length", ctypes.c_int),
        ("audio_position", ctypes.c_int),
        ("sample", ctypes.c_int),
        ("user_data", ctypes.c_void_p),
        ("id", _EventId),
    ]


class _Voice(ctypes.Structure):
    """``espeak_VOICE`` of speak_lib.h; ``languages`` is a packed list, read as raw bytes."""

    _fields_ = [
        ("name", ctypes.c_char_p),
        ("languages", ctypes.c_void_p),
        ("identifier", ctypes.c_char_p),
        ("gender", ctypes.c_ubyte),
        ("age", ctypes.c_ubyte),
        ("variant", ctypes.c_ubyte),
        ("xx1", ctypes.c_ubyte),
        ("score", ctypes.c_int),
        ("spare", ctypes.c_void_p),
    ]


_SynthCallback = ctypes.CFUNCTYPE(
    ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event)
)


@dataclass(frozen=True)
class WordTiming:
    """One espeak word unit: ``word`` is ``text[char_start:char_start + len(word)]``.

    Usually one word of the text; several (space-separated) where espeak merged them.
    """

    word: str
    start_s: float
    end_s: float
    char_start: int


@dataclass(frozen=True)
class PhoneTiming:
    """One espeak phoneme (its ASCII mnemonic, e.g. ``'aa``, ``D``, ``_:``)."""

    phone: str
    start_s: float
    end_s: float

    @property
    def is_pause(self) -> bool:
        return self.phone.startswith("_")


@dataclass(frozen=True)
class Utterance:
    """Synthesised speech: ``samples`` float32 (N,) in [-1, 1] at ``sample_rate`` Hz."""

    samples: np.ndarray
    sample_rate: int
    words: tuple[WordTiming, ...]
    phones: tuple[PhoneTiming, ...]
    text: str
    voice: str

    @property
    def duration_s(self) -> float:
        return self.samples.shape[0] / self.sample_rate


@dataclass(frozen=True)
class Voice:
    """An installed espeak-ng voice; ``identifier`` (e.g. ``gmw/en-US``) names its file."""

    name: str
    identifier: str
    languages: tuple[str, ...]


@dataclass(frozen=True)
class _RawWord:
    text_position: int
    length: int
    audio_ms: int


@dataclass(frozen=True)
class _RawPhone:
    phone: str
    text_position: int
    audio_ms: int


class _Engine:
    """A freshly loaded espeak-ng synthesiser; use only while holding ``_LOCK``, then close()."""

    def __init__(self, library_path: str, data_path: str) -> None:
        try:
            lib = ctypes.CDLL(library_path)
        except OSError as error:
            message = f"{library_path}: cannot load libespeak-ng: {error}"
            raise SpeechSynthesisError(message) from error
        lib.espeak_Terminate.argtypes = []
        lib.espeak_Terminate.restype = ctypes.c_int
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        lib.espeak_Initialize.restype = ctypes.c_int
        lib.espeak_SetSynthCallback.argtypes = [_SynthCallback]
        lib.espeak_SetSynthCallback.restype = None
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetVoiceByName.restype = ctypes.c_int
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.espeak_SetParameter.restype = ctypes.c_int
        lib.espeak_Synth.argtypes = [
            ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
            ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p,
        ]  # fmt: skip
        lib.espeak_Synth.restype = ctypes.c_int
        lib.espeak_ListVoices.argtypes = [ctypes.c_void_p]
        lib.espeak_ListVoices.restype = ctypes.POINTER(ctypes.POINTER(_Voice))
        sample_rate = lib.espeak_Initialize(
            _AUDIO_OUTPUT_SYNCHRONOUS, 0, data_path.encode(), _INITIALIZE_PHONEME_EVENTS
        )
        if sample_rate <= 0:
            _ctypes.dlclose(lib._handle)
            raise SpeechSynthesisError(f"{data_path}: espeak_Initialize failed ({sample_rate})")
        self.lib = lib
        self.sample_rate = sample_rate
        self.data_path = Path(data_path)
        self._chunks: list[np.ndarray] = []
        self._words: list[_RawWord] = []
        self._phones: list[_RawPhone] = []
        # ctypes frees the trampoline with this object: it must outlive every synthesis.
        self._callback = _SynthCallback(self._on_synth)
        lib.espeak_SetSynthCallback(self._callback)

    def close(self) -> None:
        """Terminate and unload the library; this engine is unusable afterwards."""
        self.lib.espeak_Terminate()
        _ctypes.dlclose(self.lib._handle)

    def _on_synth(self, wav: ctypes._Pointer, n_samples: int, events: ctypes._Pointer) -> int:
        if wav and n_samples > 0:
            self._chunks.append(np.ctypeslib.as_array(wav, shape=(n_samples,)).copy())
        i = 0
        while events[i].type != _EVENT_LIST_TERMINATED:
            event = events[i]
            if event.type == _EVENT_WORD:
                self._words.append(
                    _RawWord(event.text_position, event.length, event.audio_position)
                )
            elif event.type == _EVENT_PHONEME:
                name = event.id.string.decode("ascii", errors="replace")
                self._phones.append(_RawPhone(name, event.text_position, event.audio_position))
            i += 1
        return 0

    def synthesize(
        self, text: str, voice: str, rate_wpm: int, pitch: int
    ) -> tuple[np.ndarray, list[_RawWord], list[_RawPhone]]:
        """int16 samples (N,) at ``self.sample_rate`` and the raw WORD and PHONEME events."""
        self._select_voice(voice)
        for parameter, value in ((_PARAM_RATE, rate_wpm), (_PARAM_PITCH, pitch)):
            if self.lib.espeak_SetParameter(parameter, value, 0) != _EE_OK:
                raise SpeechSynthesisError(f"espeak_SetParameter({parameter}, {value}) failed")
        self._chunks, self._words, self._phones = [], [], []
        encoded = text.encode("utf-8")
        status = self.lib.espeak_Synth(
            encoded, len(encoded) + 1, 0, _POS_CHARACTER, 0, _CHARS_UTF8, None, None
        )
        if status != _EE_OK:
            raise SpeechSynthesisError(f"espeak_Synth failed ({status}) for text {text[:60]!r}")
        samples = np.concatenate(self._chunks) if self._chunks else np.zeros(0, np.int16)
        return samples, self._words, self._phones

    def _select_voice(self, spec: str) -> None:
        """Select ``spec``: a voice name, voice file name or language, with optional +variant.

        espeak_SetVoiceByName knows names and file names ("en-us", "English (Great Britain)")
        but not every language code ("en-gb" lives in the file "en"), and ignores unknown
        variants, so both are checked here.
        """
        base, _, variant = spec.partition("+")
        if variant and not (self.data_path / "voices" / "!v" / variant).is_file():
            raise SpeechInputError(
                f"espeak-ng voice {spec!r}: no variant {variant!r} in {self.data_path}/voices/!v"
            )
        if self.lib.espeak_SetVoiceByName(spec.encode()) == _EE_OK:
            return
        by_language = [v for v in self.voices() if v.languages and v.languages[0] == base.lower()]
        suffix = f"+{variant}" if variant else ""
        if not by_language or self.lib.espeak_SetVoiceByName(
            (by_language[0].name + suffix).encode()
        ) != _EE_OK:
            raise SpeechInputError(f"espeak-ng voice {spec!r}: not found (see list_voices())")

    def voices(self) -> tuple[Voice, ...]:
        listed = self.lib.espeak_ListVoices(None)
        found: list[Voice] = []
        i = 0
        while listed[i]:
            entry = listed[i].contents
            found.append(
                Voice(
                    name=(entry.name or b"").decode("utf-8"),
                    identifier=(entry.identifier or b"").decode("utf-8"),
                    languages=_unpack_languages(entry.languages),
                )
            )
            i += 1
        return tuple(found)


def _unpack_languages(address: int | None) -> tuple[str, ...]:
    """Languages of a packed ``espeak_VOICE.languages``: (priority byte, name, NUL)*, NUL."""
    languages: list[str] = []
    offset = 0
    while address and ctypes.string_at(address + offset, 1) != b"\0":
        name = ctypes.string_at(address + offset + 1)
        languages.append(name.decode("utf-8"))
        offset += len(name) + 2
    return tuple(languages)


_LOCK = threading.Lock()


@cache
def _library_paths() -> tuple[str, str]:
    import espeakng_loader

    return espeakng_loader.get_library_path(), espeakng_loader.get_data_path()


@contextmanager
def _engine() -> Iterator[_Engine]:
    """A fresh synthesiser for one call, under the module lock."""
    with _LOCK:
        engine = _Engine(*_library_paths())
        try:
            yield engine
        finally:
            engine.close()


@dataclass(frozen=True)
class _Unit:
    """Consecutive WORD events spoken for one stretch of text starting at ``char_start``."""

    char_start: int
    events: tuple[_RawWord, ...]


def _group_units(text: str, words: list[_RawWord]) -> list[_Unit]:
    """WORD events grouped into text units, correcting espeak's positions.

    When espeak speaks one token as several words it reports the later ones at the first
    one's position plus one with the first one's length, a span that starts inside the token
    and runs past it. Inside a dictionary phrase ("too much", "most of") such an event is the
    next token; inside a number ("1990" -> "nineteen ninety") it continues the number, as do
    events on characters that start no token (the "." of "Ph.D.").
    """
    tokens = list(_WORD_AT.finditer(text))
    token_starts = [t.start() for t in tokens]
    token_start_set = set(token_starts)
    units: list[_Unit] = []
    for raw in words:
        pos = raw.text_position - 1
        k = bisect_right(token_starts, pos) - 1
        phrase_quirk = (
            k >= 0
            and k + 1 < len(tokens)
            and tokens[k].start() < pos < tokens[k].end() < pos + raw.length
            and not tokens[k].group(0).isdigit()
        )
        if phrase_quirk:
            pos = tokens[k + 1].start()
        if units and pos not in token_start_set:
            units[-1] = _Unit(units[-1].char_start, units[-1].events + (raw,))
        else:
            units.append(_Unit(pos, (raw,)))
    return units


def _unit_text(text: str, unit: _Unit, limit: int) -> tuple[int, str]:
    """(offset, text) of the words from the unit's start up to ``limit`` (the next unit's).

    espeak's event ``length`` stops at an apostrophe or hyphen ("Don't" gives 3) and omits
    merged words, so the span runs from the first to the last word character before ``limit``.
    """
    found = list(_WORD_AT.finditer(text, unit.char_start, max(limit, unit.char_start + 1)))
    if found:
        return found[0].start(), text[found[0].start() : found[-1].end()]
    length = max(unit.events[0].length, 1)
    return unit.char_start, text[unit.char_start : unit.char_start + length]


def _phone_timings(phones: list[_RawPhone], duration_s: float) -> tuple[PhoneTiming, ...]:
    """Each phone ends where the next starts; the last one at the end of the audio."""
    starts = [p.audio_ms / 1000.0 for p in phones]
    ends = starts[1:] + [max(duration_s, starts[-1])] if starts else []
    return tuple(
        PhoneTiming(p.phone, start, end) for p, start, end in zip(phones, starts, ends, strict=True)
    )


def _word_timings(
    text: str,
    words: list[_RawWord],
    phones: list[_RawPhone],
    timed: tuple[PhoneTiming, ...],
    duration_s: float,
) -> tuple[WordTiming, ...]:
    """Word units from WORD events; ``timed[i]`` is the timing of ``phones[i]``.

    A phone belongs to the WORD event whose text position it carries.
    """
    last_end: dict[int, float] = {}
    for raw, timing in zip(phones, timed, strict=True):
        if not timing.is_pause:
            last_end[raw.text_position] = timing.end_s
    units = _group_units(text, words)
    timings: list[WordTiming] = []
    for i, unit in enumerate(units):
        start_s = unit.events[0].audio_ms / 1000.0
        if i + 1 < len(units):
            next_start_s = units[i + 1].events[0].audio_ms / 1000.0
            limit = units[i + 1].char_start
        else:
            next_start_s, limit = duration_s, len(text)
        ends = [last_end[e.text_position] for e in unit.events if e.text_position in last_end]
        end_s = min(max(ends), next_start_s) if ends else next_start_s
        char_start, word = _unit_text(text, unit, limit)
        timings.append(WordTiming(word, start_s, max(end_s, start_s), char_start))
    return tuple(timings)


def _resample(samples: np.ndarray, source_rate: int, target_rate: int) -> np.ndarray:
    """float32 (N,) at ``source_rate`` -> float32 (M,) at ``target_rate``, M = N * t / s."""
    if target_rate == source_rate:
        return samples
    divisor = math.gcd(source_rate, target_rate)
    resampled = resample_poly(samples, target_rate // divisor, source_rate // divisor)
    return resampled.astype(np.float32)


def synthesize(
    text: str,
    voice: str = "en-us",
    rate_wpm: int = 160,
    pitch: int = 50,
    sample_rate: int | None = None,
) -> Utterance:
    """Speak ``text`` with espeak-ng; timings in seconds from the start of the audio.

    ``voice`` is an espeak-ng voice name or language (``en-us``, ``en-gb``, ``en-gb-scotland``),
    optionally with a variant (``en-us+f3``). ``sample_rate`` resamples the audio (native
    22050 Hz otherwise); timings are unchanged.
    """
    if not text.strip():
        raise SpeechInputError("synthesize: text is empty")
    if "\0" in text:
        raise SpeechInputError("synthesize: text contains a NUL character")
    if not _RATE_RANGE[0] <= rate_wpm <= _RATE_RANGE[1]:
        raise SpeechInputError(f"synthesize: rate_wpm {rate_wpm} outside {_RATE_RANGE}")
    if not _PITCH_RANGE[0] <= pitch <= _PITCH_RANGE[1]:
        raise SpeechInputError(f"synthesize: pitch {pitch} outside {_PITCH_RANGE}")
    if sample_rate is not None and sample_rate <= 0:
        raise SpeechInputError(f"synthesize: sample_rate must be positive, got {sample_rate}")
    with _engine() as engine:
        raw_samples, raw_words, raw_phones = engine.synthesize(text, voice, rate_wpm, pitch)
        native_rate = engine.sample_rate
    duration_s = raw_samples.shape[0] / native_rate
    phones = _phone_timings(raw_phones, duration_s)
    words = _word_timings(text, raw_words, raw_phones, phones, duration_s)
    samples = raw_samples.astype(np.float32) / 32768.0
    rate = native_rate if sample_rate is None else sample_rate
    return Utterance(
        samples=_resample(samples, native_rate, rate),
        sample_rate=rate,
        words=words,
        phones=phones,
        text=text,
        voice=voice,
    )


def list_voices() -> tuple[Voice, ...]:
    """The installed English voices (a language ``en`` or ``en-*``)."""
    with _engine() as engine:
        voices = engine.voices()
    return tuple(
        v for v in voices if any(lang == "en" or lang.startswith("en-") for lang in v.languages)
    )
