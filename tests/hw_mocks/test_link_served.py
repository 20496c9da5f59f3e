"""Issue 17 row 11: a second mock board on a link already served is refused; the first keeps it."""

import os

import pytest

from host_sdk.board import TriggerBoard
from hw_mocks.board import MockTriggerBoard


def test_a_served_link_is_not_taken_over(tmp_path):
    link = str(tmp_path / "ttyMOCAP")
    with MockTriggerBoard() as first:
        path = first.open_pty(link=link)
        with MockTriggerBoard() as second:
            with pytest.raises(FileExistsError, match="another board serves it"):
                second.open_pty(link=link)
        # the second board's exit left the first one's link alone
        assert os.readlink(link) == path
        with TriggerBoard.open(link) as b:
            assert b.status().state == "IDLE"
    assert not os.path.lexists(link)
