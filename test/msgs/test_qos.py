"""The image QoS a reader or writer of K frames at once gets."""

from __future__ import annotations

from offemma_msgs_py.qos import IMAGE_QOS, image_qos_keeping


def test_k_frames_are_kept_and_the_rest_of_the_profile_stays() -> None:
    assert image_qos_keeping(1) is IMAGE_QOS
    kept = image_qos_keeping(8)
    assert kept.depth == 8 and IMAGE_QOS.depth == 1
    assert (kept.history, kept.reliability, kept.durability) == \
        (IMAGE_QOS.history, IMAGE_QOS.reliability, IMAGE_QOS.durability)
