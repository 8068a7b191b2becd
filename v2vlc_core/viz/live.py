"""The live view without ROS: ROS messages (CDR bytes) served over the Foxglove WebSocket protocol
with ``foxglove-sdk`` (the ``viz`` extra), as Foxglove opens a ROS 2 bag: one channel per topic,
schema encoding ``ros2msg`` (``scenes.bag`` schema texts), message encoding ``cdr``, log time the
message's stamp on the replay's clock (``runtime.frames.SceneClock``, like the recorder). ``/tf`` is built from the messages
that carry a vehicle's pose (``runtime.frames.TfFromPoses``): the node forwards bytes only.
"""

from __future__ import annotations

import threading

from ..msg_types import TF_MESSAGE
from ..runtime.frames import Cdr, SceneClock, StampReader, TfFromPoses
from ..topics import TF
from . import VizUnavailableError


def _foxglove():
    try:
        import foxglove
    except ImportError:
        raise VizUnavailableError("the live view needs foxglove-sdk: pip install 'v2vlc_core[viz]' "
                                  "(make setup installs it)") from None
    return foxglove


class LiveView:
    """A Foxglove WebSocket server on ``host:port`` (0: any free port, see :attr:`port`) with one
    channel per ``topics`` entry ``{topic: type}``, plus ``/tf`` when ``topics`` or ``tf_types``
    carry poses. :meth:`log` serves one message; :meth:`fully_subscribed` says whether a client
    subscribed to every channel."""

    def __init__(self, topics: dict, host: str = "127.0.0.1", port: int = 8765, tf_types=()) -> None:
        fg = _foxglove()
        self.cdr = Cdr()
        self.stamp_of, self.tf_of = StampReader(self.cdr), TfFromPoses(self.cdr)
        self.ctx = fg.Context()
        self.types = dict(topics)
        self.channels = {t: self._channel(fg, t, typ) for t, typ in self.types.items()}
        if any(TfFromPoses.carries_pose(t) for t in (*self.types.values(), *tf_types)):
            self.channels[TF] = self._channel(fg, TF, TF_MESSAGE)
        self._lock = threading.Lock()
        self._subscribed: dict[int, set] = {}   # channel id -> client ids
        self.clock = SceneClock()
        self.server = fg.start_server(name="v2vlc", host=host, port=port, context=self.ctx,
                                      server_listener=self)

    def _channel(self, fg, topic: str, type_name: str):
        schema = fg.Schema(name=type_name, encoding="ros2msg", data=self.cdr.definition(type_name).encode())
        return fg.Channel(topic, schema=schema, message_encoding="cdr", context=self.ctx)

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self.server.port

    # foxglove.ServerListener: who is subscribed to what
    def on_subscribe(self, client, channel) -> None:
        with self._lock:
            self._subscribed.setdefault(channel.id, set()).add(client.id)

    def on_unsubscribe(self, client, channel) -> None:
        with self._lock:
            self._subscribed.get(channel.id, set()).discard(client.id)

    def fully_subscribed(self) -> bool:
        """True once some client is subscribed to every channel."""
        with self._lock:
            return all(self._subscribed.get(ch.id()) for ch in self.channels.values())

    def log(self, topic: str, type_name: str, data: bytes) -> None:
        """Serve one message of ``topic`` (CDR bytes of ``type_name``); a message with a pose also
        serves its ``/tf``. A topic without a channel (a ``tf_types`` source) only gives its /tf."""
        data = bytes(data)
        stamp = self.clock.log_time(topic, self.stamp_of(type_name, data))
        if stamp is None:   # before the replay's first frame: nothing to place it on
            return
        if (ch := self.channels.get(topic)) is not None:
            ch.log(data, log_time=stamp)
        if (tf := self.tf_of(type_name, data)) is not None:
            self.channels[TF].log(tf, log_time=stamp)

    def close(self) -> None:
        """Stop the server."""
        self.server.stop()
