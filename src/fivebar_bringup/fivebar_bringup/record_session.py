"""
Record session topics to a rosbag2 bag without rosbag2 (``record_session``).

Usage (``ros2 run fivebar_bringup record_session`` or the installed executable)::

    record_session [TOPIC ...] [-o PATH] [--storage mcap|sqlite3] [--depth N] [--duration S]

Without topics it records the session topics (``/joint_states``, ``/fivebar/controller_state``,
``/fivebar/target``, ``/fivebar/effort_command``). Like ``ros2 bag record TOPIC ...`` it records
every requested topic whenever a publisher of it appears, for the whole session:

* a session topic's type is known, so it is subscribed from the start (reliable/volatile
  while no publisher is there): DDS discovery itself matches a reliable publisher, volatile
  or transient local, without waiting for the next graph poll. A short-lived publisher
  (``ros2 topic pub --once`` publishes as soon as one subscription - the controller's - has
  matched and exits 0.1 s later) is recorded when the recorder had matched it before it
  published: no subscriber can get a volatile message sent before it matched, so use
  ``ros2 topic pub --once -w 2`` (controller and recorder) to be sure. Another topic's type
  is learned from its first publisher;
* the graph is polled every ``--polling-interval`` s and the subscription QoS follows the
  publishers present: reliable unless a publisher is best effort, transient local only when
  every publisher is (their history is fetched), back to reliable/volatile when all have
  left; history keep-last with a deep queue (``--depth``, default 1000) so bursts are not
  dropped. A replaced subscription goes on writing until it delivers a message the new one
  has too (or, once the new one delivers, ``HANDOVER`` s have passed); the new one's
  messages are held until then, so nothing is lost or reordered, and a message received
  twice (that overlap, or a transient-local history delivered again) is written once (same
  source timestamp and publication sequence number). Incompatible-QoS events of the
  recorder's subscriptions are not logged (the next poll adapts the QoS);
* stores the CDR bytes as received (``raw=True``: no deserialise/serialise round trip) with
  the receive time (DDS ``received_timestamp``) as the bag timestamp, and the offered QoS
  profiles of the publishers seen first in metadata.yaml (rosbag2 format version 9, MCAP by
  default). A topic is added to the bag when its first publisher or message is seen.

The subscription callbacks only append to a queue; a writer thread owns the bag. SIGINT,
SIGTERM and SIGHUP stop the recording: subscriptions are destroyed, the queue is drained, the
bag is closed (footer, index and metadata written), each requested topic without a message gets
a line saying why (``record_session: /topic not recorded (no publisher seen)``) and one closing
line gives the bag path and the per-topic counts (``record_session: wrote PATH (N messages:
/topic n, ...)``). The bag is closed on every exit path, exceptions included.
"""

import argparse
import collections
import datetime
import importlib
import queue
import signal
import sys
import threading
import time

from fivebar_bringup import bagio

#: Subscription history depth: deep enough for bursts at 1 kHz while the writer catches up.
DEFAULT_DEPTH = 1000
#: Graph polling interval (s), as ``ros2 bag record --polling-interval`` (100 ms).
POLL_INTERVAL = 0.1
#: Longest handover (s) from a replaced subscription to one that delivers, if they never meet.
HANDOVER = 2.0
#: Fewest (source timestamp, sequence number) keys remembered per topic to drop duplicates.
DEDUP_WINDOW = 1000


def default_output():
    """Return ``session_YYYY_MM_DD-HH_MM_SS`` (local time) like rosbag2's default name."""
    return datetime.datetime.now().strftime('session_%Y_%m_%d-%H_%M_%S')


def import_message(msgtype):
    """Return the rclpy message class of ``pkg/msg/Type``."""
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3:
        raise ValueError(f'not a message type: {msgtype!r}')
    module = importlib.import_module(f'{parts[0]}.{parts[1]}')
    return getattr(module, parts[2])


def qos_to_rosbags(profile):
    """Convert an rclpy QoSProfile to a rosbags :class:`~rosbags.interfaces.Qos`."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    def enum(cls, value):
        name = getattr(value, 'name', None)
        if name in cls.__members__:
            return cls[name]
        try:
            return cls(int(value))
        except (ValueError, TypeError):
            return cls.UNKNOWN

    def dur(d):
        ns = int(d.nanoseconds)
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    return Qos(enum(QosHistory, profile.history), int(profile.depth),
               enum(QosReliability, profile.reliability),
               enum(QosDurability, profile.durability), dur(profile.deadline),
               dur(profile.lifespan), enum(QosLiveliness, profile.liveliness),
               dur(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


def adapted_qos(offered, depth=DEFAULT_DEPTH):
    """
    Return the subscription QoS ``ros2 bag record`` picks for publishers' ``offered`` QoS.

    Reliable unless any publisher is best effort; transient local only when all publishers
    are; keep last ``depth``. With no publishers: reliable, volatile.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    transient = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                      for p in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient
                                  else DurabilityPolicy.VOLATILE))


def describe_qos(profile):
    """Return e.g. ``reliable/volatile depth 1000``."""
    return (f'{profile.reliability.name.lower()}/{profile.durability.name.lower()} '
            f'depth {profile.depth}')


class BagSink:
    """
    Own a :class:`~fivebar_bringup.bagio.SessionWriter` in a thread fed by a queue.

    :meth:`add_topic` and :meth:`put` never block on disk; :meth:`close` drains the queue and
    closes the bag. Errors of the writer thread are kept in :attr:`errors`.
    """

    _STOP = object()

    def __init__(self, path, storage='mcap'):
        """
        Start the writer thread, which opens the bag at ``path`` (must not exist).

        The bag is created in the writer thread (sqlite3 connections belong to the thread that
        made them); an error opening it is raised here.
        """
        self.store = bagio.typestore()
        self.writer = bagio.SessionWriter(path, storage, self.store)
        self.path = self.writer.path
        self.queue = queue.SimpleQueue()
        self.errors = []
        self.received = {}
        self._closed = False
        self._opened = threading.Event()
        self._open_error = None
        self._thread = threading.Thread(target=self._run, name='bag-writer', daemon=True)
        self._thread.start()
        self._opened.wait()
        if self._open_error is not None:
            self._closed = True
            raise self._open_error

    def add_topic(self, topic, msgtype, offered):
        """Queue the creation of a connection for ``topic`` (offered: list of rosbags Qos)."""
        self.received.setdefault(topic, 0)
        self.queue.put(('topic', topic, msgtype, list(offered)))

    def put(self, topic, timestamp_ns, data):
        """Queue one serialised message."""
        self.received[topic] = self.received.get(topic, 0) + 1
        self.queue.put(('msg', topic, timestamp_ns, data))

    def _run(self):
        """Open the bag, write queued items until the stop marker, close the bag."""
        try:
            self.writer.open()
        except Exception as exc:
            self._open_error = exc
            self._opened.set()
            return
        self._opened.set()
        try:
            self._write_loop()
        finally:
            try:
                self.writer.close()
            except Exception as exc:
                self.errors.append(f'closing the bag: {type(exc).__name__}: {exc}')

    def _write_loop(self):
        """Write queued items until the stop marker."""
        while True:
            item = self.queue.get()
            if item is self._STOP:
                return
            try:
                if item[0] == 'msg':
                    _, topic, stamp, data = item
                    self.writer.write(topic, stamp, data)
                else:
                    _, topic, msgtype, offered = item
                    self.writer.add_topic(topic, msgtype, offered)
            except Exception as exc:  # keep writing the other messages
                if len(self.errors) < 20:
                    self.errors.append(f'{type(exc).__name__}: {exc}')

    @property
    def backlog(self):
        """Return the number of queued items not yet written."""
        return self.queue.qsize()

    def close(self, timeout=60.0):
        """Drain the queue, close the bag and return the per-topic counts written."""
        if not self._closed:
            self._closed = True
            self.queue.put(self._STOP)
            self._thread.join(timeout)
            if self._thread.is_alive():
                self.errors.append(f'the writer did not finish within {timeout:g} s')
        return dict(self.writer.counts)


class _Topic:
    """The recording state of one requested topic."""

    def __init__(self, name, msgtype, window):
        """Start with no subscription; ``msgtype`` None until a publisher tells it."""
        self.name = name
        self.msgtype = msgtype
        self.cls = None
        self.subscription = None
        self.qos = None
        self.generation = 0         # of the current subscription
        self.publishers = None      # publisher gids at the last poll (None: not polled yet)
        self.seen = set()           # gids of every publisher seen in the session
        self.connected = False      # the bag has the topic's connection
        # A handover: the replaced subscriptions still write until they deliver a message the
        # new one has (then the new one covers everything after); the new one's messages are
        # held meanwhile, so the bag keeps each publisher's order.
        self.retiring = []
        self.held = []              # [(receive time, data)] of the new subscription
        self.overlap = False        # an old and the new subscription delivered the same one
        self.new_delivered = False
        self.handover_until = 0.0
        self.keys = set()           # recent (source timestamp, sequence number) received
        self.order = collections.deque()
        self.window = window

    def duplicate(self, info):
        """Return True if the message of ``info`` was received already; remember it if not."""
        seq = info.get('publication_sequence_number')
        source = info.get('source_timestamp')
        if seq is None or not source:   # the middleware does not tell: keep everything
            return False
        key = (source, seq)
        if key in self.keys:
            return True
        self.keys.add(key)
        self.order.append(key)
        if len(self.order) > self.window:
            self.keys.discard(self.order.popleft())
        return False


def _ignore_event(status):
    """Ignore an event (incompatible QoS: the next poll re-subscribes with a QoS that fits)."""


class SessionRecorder:
    """The rclpy side: graph polling, adaptive-QoS raw subscriptions, callbacks into a sink."""

    def __init__(self, node, sink, topics, depth=DEFAULT_DEPTH):
        """Record ``topics`` (list of names) of ``node``'s graph into ``sink``."""
        self.node = node
        self.sink = sink
        self.topics = list(topics)
        self.depth = int(depth)
        self.failed = {}          # topic -> reason it cannot be recorded
        window = max(DEDUP_WINDOW, self.depth)
        self._state = {t: _Topic(t, bagio.SESSION_TOPICS.get(t), window) for t in self.topics}

    @property
    def subscriptions(self):
        """Return ``{topic: (subscription, qos, msgtype)}`` of the current subscriptions."""
        return {t: (s.subscription, s.qos, s.msgtype) for t, s in self._state.items()
                if s.subscription is not None}

    def publishers_seen(self, topic):
        """Return how many publishers of ``topic`` were seen in the session."""
        return len(self._state[topic].seen) if topic in self._state else 0

    def poll(self, now=None):
        """
        Follow the publishers of every requested topic (call every polling interval).

        Subscribes as soon as the type is known, re-subscribes when the QoS the publishers
        present need changes, and ends handovers.
        """
        now = time.monotonic() if now is None else now
        for topic, state in self._state.items():
            if topic in self.failed:
                continue
            if state.retiring and (state.overlap or (state.new_delivered
                                                     and now >= state.handover_until)):
                self._finish_handover(state)
            infos = self.node.get_publishers_info_by_topic(topic)
            gids = tuple(sorted(bytes(i.endpoint_gid).hex() for i in infos))
            if gids == state.publishers and state.subscription is not None:
                continue
            state.publishers = gids
            state.seen.update(gids)
            if state.msgtype is None:
                if not infos:
                    continue
                state.msgtype = infos[0].topic_type
            if state.cls is None and not self._resolve(state):
                continue
            offered = [i.qos_profile for i in infos]
            if offered and not state.connected:
                self._connect(state, offered)
            want = adapted_qos(offered, self.depth)
            if state.subscription is None or \
                    (state.qos.reliability, state.qos.durability) != \
                    (want.reliability, want.durability):
                self._subscribe(state, want, len(infos), now)

    def _resolve(self, state):
        """Import the message class of ``state``; on failure record why and return False."""
        try:
            cls = import_message(state.msgtype)
            if state.msgtype not in self.sink.store.fielddefs:
                raise LookupError(f'no definition of {state.msgtype} for the bag')
        except (ImportError, AttributeError, LookupError, ValueError) as exc:
            self.failed[state.name] = f'cannot record {state.name} ({state.msgtype}): {exc}'
            self.node.get_logger().error(self.failed[state.name])
            return False
        state.cls = cls
        return True

    def _connect(self, state, offered):
        """Add the bag connection of ``state`` with the publishers' offered QoS profiles."""
        state.connected = True
        self.sink.add_topic(state.name, state.msgtype, [qos_to_rosbags(p) for p in offered])

    def _write(self, state, stamp, data):
        """Queue one message of ``state`` for the bag (its connection first if needed)."""
        if not state.connected:   # a message before its publisher was seen in the graph
            self._connect(state, [i.qos_profile for i in
                                  self.node.get_publishers_info_by_topic(state.name)])
        self.sink.put(state.name, stamp, data)

    def _subscribe(self, state, qos, publishers, now):
        """Create the raw subscription of ``state`` with ``qos``, handing over from the old one."""
        topic = state.name
        if state.subscription is not None:
            self.node.get_logger().warning(
                f'{topic}: publishers changed, re-subscribing with {describe_qos(qos)}')
            self._finish_handover(state)
            state.retiring = [state.subscription]
            state.handover_until = now + HANDOVER
        state.generation += 1
        generation = state.generation

        def callback(data, info):
            stamp = info.get('received_timestamp') or time.time_ns()
            if not state.retiring:
                if not state.duplicate(info):
                    self._write(state, stamp, data)
            elif state.generation == generation:   # the new subscription of a handover
                state.new_delivered = True
                if state.duplicate(info):   # it has what an old one wrote: it covers the rest
                    state.overlap = True
                else:
                    state.held.append((stamp, data))
            elif state.overlap:     # the new one delivers this (not remembered: not written)
                pass
            elif state.duplicate(info):     # an old one reached what the new one holds
                state.overlap = True
            else:
                self._write(state, stamp, data)

        from rclpy.event_handler import SubscriptionEventCallbacks
        events = SubscriptionEventCallbacks(incompatible_qos=_ignore_event)
        state.subscription = self.node.create_subscription(
            state.cls, topic, callback, qos, raw=True, event_callbacks=events)
        state.qos = qos
        print(f'record_session: subscribed to {topic} ({state.msgtype}, {describe_qos(qos)}, '
              f'{publishers} publisher{"s" if publishers != 1 else ""})', flush=True)

    def _finish_handover(self, state):
        """Destroy the replaced subscriptions of ``state`` and write what the new one held."""
        for sub in state.retiring:
            self.node.destroy_subscription(sub)
        state.retiring = []
        held, state.held = state.held, []
        for stamp, data in held:
            self._write(state, stamp, data)
        state.overlap = False
        state.new_delivered = False

    def stop(self):
        """Destroy every subscription (no callback runs after this); write what is held."""
        for state in self._state.values():
            self._finish_handover(state)
            if state.subscription is not None:
                self.node.destroy_subscription(state.subscription)
                state.subscription = None


def parse_args(argv):
    """Parse the command line (ROS arguments removed first)."""
    parser = argparse.ArgumentParser(
        prog='record_session',
        description='Record five-bar session topics to a rosbag2 bag (MCAP or sqlite3) '
                    'through rosbags, with the QoS ros2 bag record would use.')
    parser.add_argument('topics', nargs='*', default=None,
                        help='topics to record (default: the session topics '
                             + ', '.join(bagio.SESSION_TOPICS) + ')')
    parser.add_argument('-o', '--output', default=None,
                        help='bag directory to create (default: session_<date>-<time>)')
    parser.add_argument('-s', '--storage', choices=sorted(bagio.STORAGES), default='mcap',
                        help='storage plugin (default: mcap, as Jazzy)')
    parser.add_argument('--depth', type=int, default=DEFAULT_DEPTH,
                        help=f'subscription queue depth (default {DEFAULT_DEPTH})')
    parser.add_argument('--duration', type=float, default=None,
                        help='stop after this many seconds (default: until a signal)')
    parser.add_argument('--polling-interval', type=float, default=POLL_INTERVAL,
                        help='graph polling interval in s (default 0.1)')
    args = parser.parse_args(argv)
    if args.depth < 1:
        parser.error('--depth must be at least 1')
    if args.polling_interval <= 0:
        parser.error('--polling-interval must be positive')
    if args.duration is not None and not args.duration > 0:
        parser.error('--duration must be positive')
    return args


def main(argv=None):
    """Run the recorder until SIGINT/SIGTERM/SIGHUP (or ``--duration``); return the exit code."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import remove_ros_args

    from fivebar_parameters.ros import StopSignals

    argv = sys.argv if argv is None else argv
    args = parse_args(remove_ros_args(args=list(argv))[1:])
    topics = args.topics or list(bagio.SESSION_TOPICS)
    output = args.output or default_output()

    # SIGINT, SIGTERM and SIGHUP stop the recording; later ones are ignored, so nothing
    # interrupts closing the bag (under ros2 launch a terminal's Ctrl+C comes twice)
    with StopSignals((signal.SIGINT, signal.SIGTERM, signal.SIGHUP)) as stop:
        try:
            sink = BagSink(output, args.storage)
        except Exception as exc:
            print(f'record_session: cannot create the bag {output}: {exc}', file=sys.stderr)
            return 2
        rclpy.init(args=list(argv), signal_handler_options=SignalHandlerOptions.NO)
        node = None
        counts = {}
        failed = {}
        seen = {}
        try:
            node = rclpy.create_node('record_session')
            recorder = SessionRecorder(node, sink, topics, args.depth)
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            print(f'record_session: recording to {sink.path} ({args.storage}): '
                  + ', '.join(topics), flush=True)
            deadline = None if args.duration is None else time.monotonic() + args.duration
            next_poll = 0.0
            while not stop.is_set():
                now = time.monotonic()
                if deadline is not None and now >= deadline:
                    break
                if now >= next_poll:
                    recorder.poll()
                    next_poll = now + args.polling_interval
                executor.spin_once(timeout_sec=min(0.05, args.polling_interval))
            # Take what is already in the subscriptions' queues, then stop receiving.
            t_end = time.monotonic() + 0.2
            while time.monotonic() < t_end:
                executor.spin_once(timeout_sec=0.01)
            recorder.stop()
            failed = dict(recorder.failed)
            seen = {t: recorder.publishers_seen(t) for t in topics}
        finally:
            counts = sink.close()
            if node is not None:
                node.destroy_node()
            if rclpy.ok():
                rclpy.shutdown()
    for topic in topics:
        if counts.get(topic):
            continue
        if topic in failed:
            why = failed[topic]
        elif seen.get(topic):
            n = seen[topic]
            why = f'{n} publisher{"s" if n != 1 else ""} seen, no message received'
        else:
            why = 'no publisher seen'
        print(f'record_session: {topic} not recorded ({why})', flush=True)
    for err in sink.errors:
        print(f'record_session: write error: {err}', file=sys.stderr, flush=True)
    total = sum(counts.values())
    # One closing line with the path and the counts (what scripts read).
    print(f'record_session: wrote {sink.path} ({total} messages: '
          + ', '.join(f'{t} {c}' for t, c in counts.items()) + ')', flush=True)
    return 1 if sink.errors else 0


if __name__ == '__main__':
    sys.exit(main())
