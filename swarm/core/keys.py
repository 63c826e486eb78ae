"""Zenoh key expressions of a run (docs/design.md, key expressions), all under `swarm/<run_id>/`."""

from __future__ import annotations

import re

_RUN_ID = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def check_run_id(run_id: str) -> str:
    """A run id is 1-64 letters, digits, '-' or '_' (it becomes a key chunk)."""
    if not _RUN_ID.fullmatch(run_id or ""):
        raise ValueError(f"run id {run_id!r}: use 1-64 letters, digits, '-' or '_'")
    return run_id


class Keys:
    """Key expressions of one run."""

    def __init__(self, run_id: str):
        self.run_id = check_run_id(run_id)
        self.prefix = f"swarm/{run_id}/"

    @classmethod
    def every_run(cls) -> Keys:
        """The keys of all runs at once (`swarm/*/...`): for a router's access rules, which
        serve any run id. Never a run's own keys: nothing may serve or publish on them."""
        keys = cls.__new__(cls)
        keys.run_id, keys.prefix = "*", "swarm/*/"
        return keys

    # world
    @property
    def join(self) -> str:
        return self.prefix + "world/join"

    @property
    def info(self) -> str:
        return self.prefix + "world/info"

    @property
    def progress(self) -> str:
        """The world's queryable: which robots' cmds of the tick are in (`Progress`)."""
        return self.prefix + "world/progress"

    @property
    def truth(self) -> str:
        return self.prefix + "world/truth"

    @property
    def events(self) -> str:
        return self.prefix + "world/events"

    @property
    def launcher_fault(self) -> str:
        """Queryable of `swarm run`'s launcher: carries out a planned agent fault."""
        return self.prefix + "launcher/fault"

    @property
    def recorder_receipt(self) -> str:
        """Queryable of the recorder: the tick of each robot's last status it received."""
        return self.prefix + "recorder/receipt"

    # robots
    def hold(self, k: int) -> str:
        """Queryable of agent k: a planned fault's hold (tick done) or resume."""
        return f"{self.prefix}robot/{k}/hold"

    def sense(self, k: int) -> str:
        return f"{self.prefix}robot/{k}/sense"

    def cmd(self, k: int) -> str:
        return f"{self.prefix}robot/{k}/cmd"

    def share(self, k: int, j: int) -> str:
        return f"{self.prefix}robot/{k}/share/{j}"

    def shares_to(self, j: int) -> str:
        return f"{self.prefix}robot/*/share/{j}"

    def map(self, k: int) -> str:
        return f"{self.prefix}robot/{k}/map"

    def status(self, k: int) -> str:
        return f"{self.prefix}robot/{k}/status"

    def busy(self, k: int) -> str:
        """Agent k to the world: a long tick still under way (`Busy`)."""
        return f"{self.prefix}robot/{k}/busy"

    def robot_keys(self, k: int) -> str:
        """Every key of robot k (`robot/<k>/**`)."""
        return f"{self.prefix}robot/{k}/**"

    @property
    def all_sense(self) -> str:
        return self.prefix + "robot/*/sense"

    @property
    def all_holds(self) -> str:
        return self.prefix + "robot/*/hold"

    @property
    def all_shares(self) -> str:
        return self.prefix + "robot/*/share/*"

    @property
    def all_cmds(self) -> str:
        return self.prefix + "robot/*/cmd"

    @property
    def all_busy(self) -> str:
        return self.prefix + "robot/*/busy"

    @property
    def all_status(self) -> str:
        return self.prefix + "robot/*/status"

    @property
    def everything(self) -> str:
        return self.prefix + "**"

    # liveliness
    def alive(self, suffix: str) -> str:
        return self.prefix + "alive/" + suffix

    # the recorder's receipt of the world's last event: the world holds its session open
    # until this token shows (or a short timeout), since closing a session can drop the
    # messages still on their way (the last truth and `end`)
    RECORDER_ENDED = "recorder/end"

    LAUNCHER = "launcher"  # liveliness suffix of a launcher that serves `launcher/fault`

    @staticmethod
    def robot_alive_suffix(k: int) -> str:
        return f"robot/{k}"

    def strip(self, key: str) -> str:
        """The key without the run prefix (the MCAP topic is `/zenoh/<that>`)."""
        return key[len(self.prefix):] if key.startswith(self.prefix) else key

    def robot_of(self, key: str) -> int | None:
        """k of a `robot/<k>/...` key, None for other keys."""
        parts = self.strip(key).split("/")
        if len(parts) >= 3 and parts[0] == "robot" and parts[1].isdigit():
            return int(parts[1])
        return None


class Topics:
    """MCAP topics of a run's log.

    A wire channel is `/zenoh/` + its key without the run prefix, so that a log of one run
    id replays under another; the Foxglove views are derived topics beside them.
    """

    RAW_PREFIX = "/zenoh/"
    WORLD_INFO = RAW_PREFIX + "world/info"
    WORLD_TRUTH = RAW_PREFIX + "world/truth"
    WORLD_EVENTS = RAW_PREFIX + "world/events"

    # views (derived data, rebuilt by `swarm log views`)
    TF = "/tf"
    SCENE = "/scene"
    LOG = "/log"
    TEAM_STATS = "/team/stats"

    @classmethod
    def raw(cls, stripped_key: str) -> str:
        """The wire channel of a key already stripped of its run prefix."""
        return cls.RAW_PREFIX + stripped_key

    @classmethod
    def is_raw(cls, topic: str) -> bool:
        return topic.startswith(cls.RAW_PREFIX)

    @classmethod
    def stripped_key(cls, topic: str) -> str:
        """The key (without run prefix) a wire channel carries."""
        return topic[len(cls.RAW_PREFIX):]

    @classmethod
    def robot_prefix(cls, k: int) -> str:
        """Prefix of every wire channel of robot k."""
        return f"{cls.RAW_PREFIX}robot/{k}/"

    @classmethod
    def robot_map(cls, k: int) -> str:
        return f"{cls.RAW_PREFIX}robot/{k}/map"

    @classmethod
    def robot_of(cls, topic: str) -> int | None:
        """k of a `/zenoh/robot/<k>/...` wire channel, None for other topics."""
        parts = topic[len(cls.RAW_PREFIX):].split("/") if cls.is_raw(topic) else []
        if len(parts) >= 3 and parts[0] == "robot" and parts[1].isdigit():
            return int(parts[1])
        return None

    @classmethod
    def sender_of(cls, topic: str) -> int:
        """`robot_of`, or -1 for other topics: the `sender` to decode a channel's messages
        with, which no message's robot matches unless the channel is a robot's."""
        k = cls.robot_of(topic)
        return -1 if k is None else k

    @classmethod
    def shares_to(cls, j: int) -> re.Pattern[str]:
        """The wire channels of every robot's shares to robot j; group 1 is the sender."""
        return re.compile("^" + re.escape(cls.RAW_PREFIX) + r"robot/(\d+)/share/" + str(j) + "$")

    @classmethod
    def is_robot_channel(cls, topic: str, leaf: str) -> bool:
        """True for `/zenoh/robot/<k>/<leaf>` of any k."""
        return topic.startswith(cls.RAW_PREFIX + "robot/") and topic.endswith("/" + leaf)

    @staticmethod
    def robot_view(k: int, layer: str) -> str:
        """A Foxglove view topic of robot k (`scan`, a grid layer, `stats`)."""
        return f"/robot_{k}/{layer}"
