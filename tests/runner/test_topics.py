"""The runner's subscription mechanism (:class:`~clmpc_app.runner.topics.Topic`) alone."""

from __future__ import annotations

import threading
import time

from clmpc_app.runner.topics import Topic


def test_subscribers_get_every_message_in_order_until_they_unsubscribe() -> None:
    topic: Topic[int] = Topic("numbers")
    a: list[int] = []
    b: list[int] = []
    stop_a = topic.subscribe(a.append)
    topic.subscribe(b.append)
    assert topic.publish(1) == [] and len(topic) == 2
    stop_a()
    topic.publish(2)
    assert a == [1] and b == [1, 2] and len(topic) == 1
    stop_a()  # twice is harmless


def test_a_raising_subscriber_is_returned_and_kept_the_others_still_get_it() -> None:
    topic: Topic[str] = Topic("words")
    got: list[str] = []

    def broken(word: str) -> None:
        raise ValueError(word)

    topic.subscribe(broken)
    topic.subscribe(got.append)
    (failure,) = topic.publish("x")
    assert failure.topic == "words" and failure.subscriber is broken
    assert isinstance(failure.error, ValueError) and "broken" in failure.name
    assert got == ["x"] and len(topic) == 2
    (again,) = topic.publish("y")        # still subscribed: called, and reported, again
    assert again.subscriber is broken and str(again.error) == "y" and got == ["x", "y"]


def test_unsubscribe_waits_for_the_call_in_flight() -> None:
    topic: Topic[int] = Topic("slow")
    entered, done = threading.Event(), threading.Event()

    def slow(_: int) -> None:
        entered.set()
        time.sleep(0.2)
        done.set()

    unsubscribe = topic.subscribe(slow)
    worker = threading.Thread(target=topic.publish, args=(1,))
    worker.start()
    assert entered.wait(5.0)
    unsubscribe()
    assert done.is_set()  # returned only after slow() finished
    worker.join(5.0)


def test_a_subscriber_may_unsubscribe_itself_while_called() -> None:
    topic: Topic[int] = Topic("once")
    got: list[int] = []

    def once(n: int) -> None:
        got.append(n)
        unsubscribe()

    unsubscribe = topic.subscribe(once)
    topic.publish(1)
    topic.publish(2)
    assert got == [1]
