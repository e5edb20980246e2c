"""The replaying ECU's fixtures (``channel``, ``replay``) for every scan tool test module."""

from tests.scantool.test_scantool_replay import channel_fixture, replay_fixture

__all__ = ["channel_fixture", "replay_fixture"]
