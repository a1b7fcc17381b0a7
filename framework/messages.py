"""What a source gives ``fw monitor``: one episode's sensor readings as timestamped messages, in time order.

A :class:`Message` is one reading as it arrives; a :class:`LiveEpisode` the messages of one episode and what is
known about it. :func:`episode_messages` replays a recorded episode as messages, :func:`chunk_stream` turns the
messages of a tick back into the short stream an encoder's ``transform`` takes, and :func:`history` the messages so
far into an episode (what the identifier labels at a detection).
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from .episodes import Episode, Stream, storage_of


@dataclass
class Message:
    """One sensor reading as it arrives: ``t`` is when it is available (s from the episode start).

    ``data`` by storage: images — one H x W x 3 uint8 frame; wav — a chunk of float32 samples (``rate``,
    ``start`` the time of its first sample); table — one row of floats (``columns``); records — one dict."""

    t: float
    modality: str
    data: Any
    rate: float | None = None
    start: float | None = None
    columns: list[str] | None = None


@dataclass
class LiveEpisode:
    """What a source opens: the messages of one episode in time order, and what is known about it.

    ``label`` and ``onset`` may be None (unknown), or be filled in only once the messages are exhausted
    (a live simulation knows its outcome at the end). ``close()`` stops a source early; ``halt(t)``, where the
    source can, stops the robot at a detection at ``t`` and says how (a dict: ``halted_at``, the robot's time)."""

    id: str
    messages: Iterator[Message]
    label: str | None = None
    onset: float | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    close: Callable[[], None] = lambda: None
    halt: Callable[[float], dict[str, Any]] | None = None


def episode_messages(
    episode: Episode, modalities: list[str] | None = None, audio_chunk_s: float = 0.05, until: float | None = None
) -> Iterator[Message]:
    """The streams of a recorded episode as messages in time order (audio in chunks of ``audio_chunk_s``)."""

    def one(stream: Stream) -> Iterator[Message]:
        kind = storage_of(stream.modality)
        times = np.asarray(stream.times, dtype=np.float64)
        if kind == "wav":
            samples = np.asarray(stream.data, dtype=np.float32)
            rate = float(stream.rate or 16000)
            n = max(1, int(round(audio_chunk_s * rate)))
            start = float(times[0]) if len(times) else 0.0
            for i in range(0, len(samples), n):
                chunk = samples[i : i + n]
                first = start + i / rate
                yield Message(first + len(chunk) / rate, stream.modality, chunk, rate=rate, start=first)
            return
        data = stream.data
        columns = list(stream.columns) if stream.columns else None
        values = np.asarray(data, dtype=np.float64).reshape(len(times), -1) if kind == "table" else None
        for i, t in enumerate(times):
            item = values[i] if values is not None else data[i]
            yield Message(float(t), stream.modality, item, columns=columns)

    wanted = [s for s in episode.streams.values() if modalities is None or s.modality in modalities]
    for msg in heapq.merge(*(one(s) for s in wanted), key=lambda m: m.t):
        if until is not None and msg.t > until:
            return
        yield msg


def chunk_stream(modality: str, messages: list[Message]) -> Stream:
    """The messages of one tick as one (short) stream, in the form encoders' ``transform`` takes."""
    kind = storage_of(modality)
    if kind == "wav":
        rate = messages[0].rate or 16000.0
        samples = np.concatenate([np.asarray(m.data, dtype=np.float32) for m in messages])
        return Stream.audio(
            samples, rate, start=messages[0].start if messages[0].start is not None else 0.0, modality=modality
        )
    times = np.array([m.t for m in messages], dtype=np.float64)
    if kind == "table":
        return Stream(
            modality,
            times,
            np.stack([np.asarray(m.data, dtype=np.float64).reshape(-1) for m in messages]),
            columns=messages[0].columns,
        )
    return Stream(modality, times, [m.data for m in messages])


def join_streams(chunks: list[Stream]) -> Stream:
    first = chunks[0]
    kind = storage_of(first.modality)
    if kind == "wav":
        return Stream.audio(
            np.concatenate([np.asarray(c.data, np.float32) for c in chunks]),
            first.rate or 16000,
            start=float(first.times[0]) if len(first.times) else 0.0,
            modality=first.modality,
        )
    times = np.concatenate([np.asarray(c.times, np.float64) for c in chunks])
    if kind == "table":
        return Stream(
            first.modality,
            times,
            np.concatenate([np.asarray(c.data).reshape(len(c.times), -1) for c in chunks]),
            columns=first.columns,
        )
    return Stream(first.modality, times, [x for c in chunks for x in c.data])


def history(episode_id: str, messages: dict[str, list[Message]]) -> Episode:
    """The messages received so far, per modality, as one episode (unlabelled): what the identifier labels at a
    detection (Algorithm 1)."""
    streams = {m: chunk_stream(m, msgs) for m, msgs in messages.items() if msgs}
    return Episode(episode_id, "", streams)


def tick_batches(messages: Iterator[Message], tick: float) -> Iterator[tuple[float, list[Message], bool]]:
    """The messages grouped by decision tick: ``(t, the messages that arrived after the previous tick and by t,
    last)`` for t = tick, 2 tick, ...; the last batch (``last`` True) closes the episode at its last message (or at
    the tick due then). ``fw monitor`` and the offline replay of a detector's rows tick the same way."""
    next_tick, last_t = tick, 0.0
    batch: list[Message] = []
    for msg in messages:
        while msg.t > next_tick + 1e-9:
            yield next_tick, batch, False
            batch = []
            last_t = next_tick
            next_tick = round(next_tick + tick, 9)
        batch.append(msg)
        last_t = max(last_t, msg.t)
    yield max(last_t, next_tick if next_tick <= last_t + tick else last_t), batch, True


FLOAT32_MAX = float(np.finfo(np.float32).max)
MAX_GAP_S = 3600.0  # a longer silence between two messages is a wrong clock (every tick in between would be played)


def message_shape(msg: Message) -> tuple[int, ...] | None:
    """What every message of a modality must share: a reading's number of values, a frame's shape (None: any)."""
    kind = storage_of(msg.modality)
    if kind == "table":
        return (int(np.asarray(msg.data).size),)
    if kind == "images":
        return tuple(np.shape(msg.data))
    return None


def check_message(msg: Message, last_t: float) -> str | None:
    """What is wrong with a message a source delivered (None: nothing): a time that is not a number, goes back or
    jumps beyond :data:`MAX_GAP_S`, a reading with a non-finite value, a frame that is not an image."""
    if not isinstance(msg, Message):
        return f"the source gave a {type(msg).__name__}, not a Message"
    if not np.isfinite(msg.t) or msg.t < last_t - 1e-9:
        return (
            f"a '{msg.modality}' message at t = {msg.t} s after one at {last_t:.4f} s: messages must come in time "
            "order, at finite times"
        )
    if msg.t - last_t > MAX_GAP_S:
        return (
            f"a '{msg.modality}' message at t = {msg.t:.6g} s, {msg.t - last_t:.6g} s after the one before (at "
            f"{last_t:.4f} s): times are seconds from the episode start, with gaps of at most {MAX_GAP_S:g} s (a "
            "clock in nanoseconds, or the wall clock's seconds since 1970?)"
        )
    kind = storage_of(msg.modality)
    if kind in ("table", "wav"):
        try:
            values = np.asarray(msg.data, dtype=np.float64)
        except (TypeError, ValueError):
            return f"the '{msg.modality}' reading at {msg.t:.4f} s is not numeric"
        if values.size == 0:
            return f"the '{msg.modality}' reading at {msg.t:.4f} s is empty"
        if not np.isfinite(values).all():
            bad = values[~np.isfinite(values)].ravel()[0]
            return f"the '{msg.modality}' reading at {msg.t:.4f} s holds {bad} (a non-finite value)"
        if np.abs(values).max() > FLOAT32_MAX:
            return (
                f"the '{msg.modality}' reading at {msg.t:.4f} s holds {np.abs(values).max():.6g}, beyond the "
                "float32 range fw computes in"
            )
    elif kind == "images":
        frame = msg.data
        if (
            not isinstance(frame, np.ndarray)
            or frame.ndim not in (2, 3)
            or frame.size == 0
            or (frame.ndim == 3 and frame.shape[2] not in (1, 3, 4))
        ):
            shape = getattr(frame, "shape", None)
            return f"the '{msg.modality}' frame at {msg.t:.4f} s is not an image (got {type(frame).__name__} {shape})"
    return None
