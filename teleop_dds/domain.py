"""A DDS participant that speaks as a ROS 2 node does: its topics under `rt/`, ROS 2's
QoS profiles, and CDR (XCDR1, what rmw_cyclonedds sends).

`loopback=True` keeps the participant on 127.0.0.1 with unicast discovery (no
multicast): tests and the sim on one machine, never heard on any other network.
"""

from __future__ import annotations

from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

LOOPBACK_CONFIG = (
    '<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface name="lo"/></Interfaces>'
    "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>60</MaxAutoParticipantIndex>"
    '<Peers><Peer address="127.0.0.1"/></Peers></Discovery></Domain></CycloneDDS>'
)
_CDR = Policy.DataRepresentation(use_cdrv0_representation=True)
#: ROS 2's `rmw_qos_profile_sensor_data`: the newest few, lost ones not resent.
SENSOR_DATA = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(5), _CDR)
#: ROS 2's default profile: reliable, volatile, keep last 10.
RELIABLE = Qos(Policy.Reliability.Reliable(0), Policy.Durability.Volatile, Policy.History.KeepLast(10), _CDR)
#: `robot_description` and `tf_static`: a late joiner gets the last sample.
LATCHED = Qos(Policy.Reliability.Reliable(0), Policy.Durability.TransientLocal, Policy.History.KeepLast(1), _CDR)


@dataclass(frozen=True)
class DdsSettings:
    """Which DDS domain, and whether it stays on this machine."""

    domain_id: int = 0
    loopback: bool = False

    def __post_init__(self):
        if not 0 <= self.domain_id <= 232:
            raise ValueError(f"a ROS 2 domain id is within 0..232 (got {self.domain_id})")


_DOMAINS: dict[int, Domain] = {}  # one configuration per domain in a process, kept alive


class Node:
    """One DDS participant with ROS 2's naming: `writer("cmd_vel", Twist)` is the topic
    `rt/cmd_vel` of type `geometry_msgs::msg::dds_::Twist_`."""

    def __init__(self, settings: DdsSettings):
        self.settings = settings
        if settings.loopback and settings.domain_id not in _DOMAINS:
            # A domain configured before its first participant keeps it on loopback.
            _DOMAINS[settings.domain_id] = Domain(settings.domain_id, LOOPBACK_CONFIG)
        self.participant = DomainParticipant(settings.domain_id)
        self._topics: dict[str, Topic] = {}

    def topic(self, name: str, kind) -> Topic:
        wire = ros_topic(name)
        if wire not in self._topics:
            self._topics[wire] = Topic(self.participant, wire, kind)
        return self._topics[wire]

    def writer(self, name: str, kind, qos: Qos = RELIABLE) -> DataWriter:
        return DataWriter(self.participant, self.topic(name, kind), qos=qos)

    def reader(self, name: str, kind, qos: Qos = RELIABLE) -> DataReader:
        return DataReader(self.participant, self.topic(name, kind), qos=qos)


def ros_topic(name: str) -> str:
    """ROS 2's name on the wire for topic `name` (`/ns/x` and `ns/x` both -> `rt/ns/x`)."""
    name = name.strip()
    if not name or any(c.isspace() for c in name):
        raise ValueError(f"not a ROS 2 topic name: {name!r}")
    return "rt/" + name.lstrip("/")
