"""Reading a truncated bag: the messages that are whole before the cut, in file order.

A bag cut short (a recorder killed, a disk full, a copy interrupted) cannot be opened by
``rosbags``: a ROS 1 ``.bag`` needs the index at its end, an MCAP file its footer, and SQLite
refuses a database shorter than its header says. ``RecoveredBag`` reads such a file from the
start instead, record by record, and stops at the first record the cut reaches; it looks to
``AnyReader`` like one of ``rosbags``' readers (``connections``, ``topics``, ``messages``), so
messages are still deserialised by ``rosbags``' typestore, built from the bag's own message
definitions as for a whole bag. ``recover`` opens one; ``sqlite_cut`` tells a truncated SQLite
database before ``rosbags`` reads it (SQLite reads the missing part of a partly written last
page as zeros, not as an error). The record framing is parsed here because ``rosbags`` reads
only through the index (ROS 1), or raises one error for a short read and for bad data alike
(MCAP): a recovery must tell the cut, which ends the read, from damage, which refuses the
bag. ``rosbags`` still decodes what it can: ROS 1 record headers (``Header``), MCAP schemas
and QoS (``get_msgdef``, ``get_qos``), ROS 2 QoS (``parse_qos``).

What counts as before the cut: a ROS 1 or MCAP message whose record lies whole in the file,
also in a chunk that is cut (a compressed chunk is decompressed as far as its bytes go); a
SQLite row whose pages all lie before the cut, in the order the rows were written, up to the
first row that does not.
"""

from riskcvar.io.bag_recovery.framing import Cut, TruncatedBag
from riskcvar.io.bag_recovery.reader import RecoveredBag, recover
from riskcvar.io.bag_recovery.sqlite import sqlite_cut

__all__ = ["Cut", "RecoveredBag", "TruncatedBag", "recover", "sqlite_cut"]
