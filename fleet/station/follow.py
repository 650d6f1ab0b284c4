"""Follow a fine-tune job over Zenoh: progress puts as they come, and the service's durable state on query."""

from __future__ import annotations

import queue
import time
from collections.abc import Callable

import zenoh

from fleet.transport import keys
from fleet.transport.messages import JobProgress, MessageError, parse_message

TERMINAL = ("published", "rejected", "failed")


def query_job(session: zenoh.Session, job_id: str, timeout_s: float = 2.0) -> JobProgress | None:
    """Ask the service for a job's durable state; None when no service answers."""
    for reply in session.get(keys.job_progress(job_id), timeout=timeout_s):
        if reply.ok is not None:
            try:
                return parse_message(JobProgress, reply.ok.payload.to_bytes())
            except MessageError:
                continue
    return None


def follow_job(session: zenoh.Session, job_id: str, *, timeout_s: float, poll_s: float = 2.0,
               on_progress: Callable[[JobProgress], None] | None = None) -> JobProgress:
    """Wait until job `job_id` is published, rejected or failed; return its final state (with reasons, model).

    Progress puts are passed to `on_progress`; every `poll_s` seconds the service is asked for the job's
    state, so a missed put or a service restart does not leave the station waiting.
    """
    events: queue.Queue[JobProgress] = queue.Queue()

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            events.put(parse_message(JobProgress, sample.payload.to_bytes()))
        except MessageError:
            pass

    sub = session.declare_subscriber(keys.job_progress(job_id), on_sample)
    deadline, next_poll = time.monotonic() + timeout_s, 0.0
    try:
        while time.monotonic() < deadline:
            if time.monotonic() >= next_poll:
                polled = query_job(session, job_id)
                next_poll = time.monotonic() + poll_s
                if polled is not None:
                    events.put(polled)
            try:
                event = events.get(timeout=0.2)
            except queue.Empty:
                continue
            if on_progress is not None:
                on_progress(event)
            if event.state in TERMINAL:
                final = query_job(session, job_id) or event  # the durable state carries reasons and model
                return final if final.state in TERMINAL else event
    finally:
        sub.undeclare()
    raise TimeoutError(f"job {job_id} did not finish within {timeout_s:.0f} s")
