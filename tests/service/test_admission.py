"""Upload admission: a bounded number of uploads send at once, the others wait in arrival order."""

from __future__ import annotations

import pytest

from fleet.service.admission import Admission


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_uploads_beyond_the_limit_wait_in_arrival_order_and_move_up_as_slots_free():
    admission = Admission(2, idle_s=10.0, clock=Clock())
    assert [admission.ask(k) for k in "abcd"] == [0, 0, 1, 2]
    assert [admission.ask(k) for k in "dcba"] == [2, 1, 0, 0]  # asking again keeps the place in line
    admission.release("a")
    assert (admission.ask("d"), admission.ask("c"), admission.sending) == (1, 0, 2)
    admission.release("b")
    admission.release("c")
    assert (admission.ask("d"), admission.sending) == (0, 1)


def test_a_silent_upload_gives_its_slot_to_the_next_in_line():
    clock = Clock()
    admission = Admission(1, idle_s=5.0, clock=clock)
    assert (admission.ask("gone"), admission.ask("next")) == (0, 1)
    for _ in range(3):  # 'next' keeps asking, 'gone' says nothing for 6 s
        clock.now += 2.0
        position = admission.ask("next")
    assert position == 0
    admission.touch("next")
    clock.now += 4.0
    assert (admission.ask("gone"), admission.ask("next")) == (1, 0)  # back: it queues behind the active one


def test_a_limit_below_one_upload_is_refused():
    with pytest.raises(ValueError, match="admission limit 0 must be at least 1 upload"):
        Admission(0)
