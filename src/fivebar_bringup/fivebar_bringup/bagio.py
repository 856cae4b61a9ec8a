"""
Rosbag2 session bags through rosbags: type registration, writing and reading (no rclpy).

The fivebar_msgs types are registered from the package's own ``.msg`` files (found through the
ament index, ``share/fivebar_msgs/msg``, or the source tree next to this package for offline
use), so there are no hand-copied definitions. The standard types come from rosbags' ROS 2 Jazzy
store.

* :func:`typestore` — a Jazzy typestore with fivebar_msgs registered (cached);
* :func:`open_writer` — a :class:`SessionWriter` for the session topics (MCAP or sqlite3,
  rosbag2 format version 9 as Jazzy's ``ros2 bag record`` writes it, with the offered QoS
  profiles in the metadata);
* :func:`read_session` — a :class:`Session` of numpy arrays per topic (header stamps and
  receive times in s), or :class:`SessionError` with one line naming what is missing.
"""

from dataclasses import dataclass, field
import functools
import os
from pathlib import Path

import numpy as np
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg, get_typestore, Stores

#: The topics of a session and their types (what the analysis reads).
JOINT_STATES = '/joint_states'
CONTROLLER_STATE = '/fivebar/controller_state'
TARGET = '/fivebar/target'
EFFORT_COMMAND = '/fivebar/effort_command'
SESSION_TOPICS = {
    JOINT_STATES: 'sensor_msgs/msg/JointState',
    CONTROLLER_STATE: 'fivebar_msgs/msg/ControllerState',
    TARGET: 'geometry_msgs/msg/PointStamped',
    EFFORT_COMMAND: 'sensor_msgs/msg/JointState',
}
#: Topics a bag must hold for :func:`read_session` by default.
REQUIRED_TOPICS = (JOINT_STATES, CONTROLLER_STATE)
#: Storage plugins accepted by :func:`open_writer`.
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
#: rosbag2 metadata version written by ROS 2 Jazzy.
BAG_VERSION = 9
#: The fivebar interface package and its message files.
MSGS_PACKAGE = 'fivebar_msgs'
#: rmw's infinite duration (RMW_DURATION_INFINITE) as rosbag2 writes it, (sec, nsec).
INFINITE = QosTime(9223372036, 854775807)


class SessionError(Exception):
    """A bag that cannot be analysed; the message is one line naming what is missing."""


# --------------------------------------------------------------------------- types
def msg_directories():
    """
    Return the candidate directories holding fivebar_msgs' ``.msg`` files, best first.

    ``FIVEBAR_MSGS_DIR`` (environment) first, then the ament index's share directory, then the
    source tree (``src/fivebar_msgs/msg`` beside this package) for offline use.
    """
    dirs = []
    env = os.environ.get('FIVEBAR_MSGS_DIR')
    if env:
        dirs.append(Path(env))
    try:
        from ament_index_python.packages import (get_package_share_directory,
                                                 PackageNotFoundError)
        try:
            dirs.append(Path(get_package_share_directory(MSGS_PACKAGE)) / 'msg')
        except (PackageNotFoundError, OSError):  # not installed, or no AMENT_PREFIX_PATH
            pass
    except ImportError:  # pragma: no cover - ament_index is part of every ROS install
        pass
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent / MSGS_PACKAGE / 'msg'
        if candidate.is_dir():
            dirs.append(candidate)
            break
        candidate = parent / 'src' / MSGS_PACKAGE / 'msg'
        if candidate.is_dir():
            dirs.append(candidate)
            break
    return dirs


def find_msg_files():
    """Return ``{type name: path}`` of the fivebar_msgs ``.msg`` files of the first usable dir."""
    for directory in msg_directories():
        files = sorted(directory.glob('*.msg'))
        if files:
            return {f'{MSGS_PACKAGE}/msg/{f.stem}': f for f in files}
    raise SessionError(f'cannot find the {MSGS_PACKAGE} .msg files (not in the ament index, '
                       'FIVEBAR_MSGS_DIR or the source tree)')


@functools.lru_cache(maxsize=1)
def typestore():
    """Return a ROS 2 Jazzy typestore with the fivebar_msgs messages registered (cached)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, path in find_msg_files().items():
        types.update(get_types_from_msg(path.read_text(encoding='utf-8'), name))
    store.register(types)
    return store


def type_hash(msgtype):
    """Return the RIHS01 hash of ``msgtype`` in :func:`typestore`."""
    return typestore().hash_rihs01(msgtype)


# --------------------------------------------------------------------------- QoS
def default_qos(depth=10, reliable=True, transient_local=False):
    """Return a rosbags :class:`Qos` like rclpy's default publisher profile (keep last 10)."""
    return Qos(QosHistory.KEEP_LAST, int(depth),
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               INFINITE, INFINITE, QosLiveliness.AUTOMATIC, INFINITE, False)


# --------------------------------------------------------------------------- writing
class SessionWriter:
    """
    A rosbag2 writer with one connection per session topic; use as a context manager.

    :meth:`write` takes CDR bytes (what ``rclpy`` delivers with ``raw=True`` or
    ``serialize_message`` returns); :meth:`write_msg` serialises a rosbags message object.
    Timestamps are integer nanoseconds (the receive time, as ``ros2 bag record`` stores it).
    """

    def __init__(self, path, storage='mcap', store=None):
        """Create (not yet open) a writer for a new bag directory ``path``."""
        if storage not in STORAGES:
            raise ValueError(f'storage must be one of {sorted(STORAGES)}, got {storage!r}')
        self.path = Path(path)
        self.storage = storage
        self.store = store if store is not None else typestore()
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=STORAGES[storage])
        self.connections = {}
        self.counts = {}
        self._open = False

    def open(self):
        """Create the bag directory and its storage file."""
        self._writer.open()
        self._open = True
        return self

    def add_topic(self, topic, msgtype, qos=None):
        """Add a connection for ``topic`` with offered QoS profiles ``qos`` (list of Qos)."""
        if topic in self.connections:
            return self.connections[topic]
        if qos is None:
            qos = [default_qos()]
        elif isinstance(qos, Qos):
            qos = [qos]
        conn = self._writer.add_connection(topic, msgtype, typestore=self.store,
                                           serialization_format='cdr',
                                           offered_qos_profiles=list(qos))
        self.connections[topic] = conn
        self.counts[topic] = 0
        return conn

    def write(self, topic, timestamp_ns, data):
        """Write one CDR-serialised message on ``topic`` at ``timestamp_ns``."""
        self._writer.write(self.connections[topic], int(timestamp_ns), data)
        self.counts[topic] += 1

    def write_msg(self, topic, timestamp_ns, msg):
        """Serialise a rosbags message object and write it."""
        msgtype = self.connections[topic].msgtype
        self.write(topic, timestamp_ns, self.store.serialize_cdr(msg, msgtype))

    def close(self):
        """Finish the storage file and write metadata.yaml (idempotent)."""
        if self._open:
            self._open = False
            self._writer.close()

    @property
    def is_open(self):
        """Return True between :meth:`open` and :meth:`close`."""
        return self._open

    def __enter__(self):
        """Open on entering the context."""
        return self.open() if not self._open else self

    def __exit__(self, *exc):
        """Close on leaving the context, whatever happened."""
        self.close()
        return False


def open_writer(path, storage='mcap', topics=None, qos=None, store=None):
    """
    Open a :class:`SessionWriter` at ``path`` with connections for ``topics``.

    ``topics`` maps topic → type (default :data:`SESSION_TOPICS`); ``qos`` maps topic → list
    of rosbags :class:`Qos` offered by its publishers (default: one reliable/volatile keep-last-10
    profile, rclpy's default). Raises ``ValueError`` for an unknown storage and rosbags'
    ``WriterError`` when ``path`` exists.
    """
    writer = SessionWriter(path, storage, store)
    writer.open()
    try:
        for topic, msgtype in (SESSION_TOPICS if topics is None else topics).items():
            writer.add_topic(topic, msgtype, (qos or {}).get(topic))
    except BaseException:
        writer.close()
        raise
    return writer


# --------------------------------------------------------------------------- messages
def _time(store, ns):
    ns = int(ns)
    time_cls = store.types['builtin_interfaces/msg/Time']
    return time_cls(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(stamp_ns, frame_id='', store=None):
    """Return a std_msgs/Header with ``stamp_ns`` (int ns)."""
    store = store or typestore()
    return store.types['std_msgs/msg/Header'](stamp=_time(store, stamp_ns), frame_id=frame_id)


def joint_state(stamp_ns, names=('theta1', 'theta2'), position=(), velocity=(), effort=(),
                store=None):
    """Return a rosbags sensor_msgs/JointState."""
    store = store or typestore()
    return store.types['sensor_msgs/msg/JointState'](
        header=header(stamp_ns, '', store), name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.asarray(effort, dtype=np.float64))


def point_stamped(stamp_ns, point, frame_id='fivebar_base', store=None):
    """Return a rosbags geometry_msgs/PointStamped at ``point`` (2 or 3 numbers, m)."""
    store = store or typestore()
    p = list(point) + [0.0] * (3 - len(point))
    return store.types['geometry_msgs/msg/PointStamped'](
        header=header(stamp_ns, frame_id, store),
        point=store.types['geometry_msgs/msg/Point'](x=float(p[0]), y=float(p[1]),
                                                     z=float(p[2])))


def controller_state(stamp_ns, store=None, **values):
    """
    Return a rosbags fivebar_msgs/ControllerState; unspecified fields are zero/empty.

    Per-joint fields take 2 numbers, ``saturated`` 2 bools, the points/vectors 2 or 3 numbers.
    """
    store = store or typestore()
    cls = store.types['fivebar_msgs/msg/ControllerState']
    point = store.types['geometry_msgs/msg/Point']
    vector = store.types['geometry_msgs/msg/Vector3']
    kwargs = {'header': header(stamp_ns, values.pop('frame_id', 'fivebar_base'), store)}
    for name, ftype in store.fielddefs['fivebar_msgs/msg/ControllerState'][1]:
        if name == 'header':
            continue
        given = values.pop(name, None)
        kind = ftype[0]
        if name == 'mode':
            kwargs[name] = given if given is not None else 'position'
        elif name == 'joint_names':
            kwargs[name] = list(given) if given is not None else ['theta1', 'theta2']
        elif name == 'saturated':
            kwargs[name] = np.asarray(given if given is not None else (False, False), dtype=bool)
        elif kind == 1:  # a scalar (wall_penetration, passivity_*)
            kwargs[name] = float(given or 0.0)
        elif kind == 3:  # fixed-size array
            kwargs[name] = np.asarray(given if given is not None else (0.0, 0.0),
                                      dtype=np.float64)
        else:
            p = list(given) if given is not None else []
            p = [float(v) for v in p] + [0.0] * (3 - len(p))
            cls_ = point if ftype[1] == 'geometry_msgs/msg/Point' else vector
            kwargs[name] = cls_(x=p[0], y=p[1], z=p[2])
    if values:
        raise TypeError(f'unknown ControllerState fields: {sorted(values)}')
    return cls(**kwargs)


# --------------------------------------------------------------------------- reading
@dataclass
class TopicData:
    """
    Arrays of one topic: header stamps and bag (receive) times, and named fields.

    ``stamp_ns``/``recv_ns`` are exact int64 nanoseconds; ``stamp``/``recv`` the same in
    float seconds (absolute epoch times in float64 resolve about 0.2 µs; use :meth:`seconds`
    for times relative to an origin at full precision).
    """

    topic: str
    msgtype: str
    stamp_ns: np.ndarray
    recv_ns: np.ndarray
    fields: dict = field(default_factory=dict)
    names: list = field(default_factory=list)  #: joint names the per-joint columns follow

    def __len__(self):
        """Return the number of messages."""
        return int(self.recv_ns.size)

    @property
    def stamp(self):
        """Return the header stamps (s, float)."""
        return self.stamp_ns * 1e-9

    @property
    def recv(self):
        """Return the receive (bag) times (s, float)."""
        return self.recv_ns * 1e-9

    @property
    def time_ns(self):
        """Return the header stamps where set (non-zero), else the receive times (int ns)."""
        return np.where(self.stamp_ns > 0, self.stamp_ns, self.recv_ns)

    def seconds(self, origin_ns, which='time'):
        """Return ``time_ns``, ``stamp_ns`` or ``recv_ns`` minus ``origin_ns``, in s."""
        values = {'time': self.time_ns, 'stamp': self.stamp_ns, 'recv': self.recv_ns}[which]
        return (values - np.int64(origin_ns)).astype(float) * 1e-9

    def __getattr__(self, name):
        """Give the arrays of :attr:`fields` as attributes."""
        fields_ = self.__dict__.get('fields', {})
        if name in fields_:
            return fields_[name]
        raise AttributeError(name)


@dataclass
class Session:
    """A read session bag: one :class:`TopicData` per topic present."""

    path: Path
    storage: str
    topics: dict
    counts: dict
    warnings: list = field(default_factory=list)

    def get(self, topic):
        """Return the :class:`TopicData` of ``topic`` or None."""
        return self.topics.get(topic)

    @property
    def joint_states(self):
        """Return /joint_states data or None."""
        return self.topics.get(JOINT_STATES)

    @property
    def controller_state(self):
        """Return /fivebar/controller_state data or None."""
        return self.topics.get(CONTROLLER_STATE)

    @property
    def target(self):
        """Return /fivebar/target data or None."""
        return self.topics.get(TARGET)

    @property
    def effort_command(self):
        """Return /fivebar/effort_command data or None."""
        return self.topics.get(EFFORT_COMMAND)

    @property
    def start_ns(self):
        """Return the earliest header stamp or receive time over all topics (int ns), or 0."""
        starts = [int(min(d.time_ns.min(), d.recv_ns.min()))
                  for d in self.topics.values() if len(d)]
        return min(starts) if starts else 0


def _stamp_ns(msg):
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def _joint_rows(msgs, names_ref):
    """Stack the position/velocity/effort of JointStates in the order of ``names_ref``."""
    n = len(msgs)
    out = {k: np.full((n, len(names_ref)), np.nan) for k in ('position', 'velocity', 'effort')}
    index = {name: i for i, name in enumerate(names_ref)}
    slow = []
    for key in ('position', 'velocity', 'effort'):
        # Fast path: every message names the joints in the reference order with full arrays.
        try:
            if all(list(m.name) == names_ref for m in msgs):
                out[key] = np.array([getattr(m, key) for m in msgs],
                                    dtype=float).reshape(n, len(names_ref))
                continue
        except ValueError:
            pass
        slow.append(key)
    if not slow:
        return out
    for row, msg in enumerate(msgs):
        names = list(msg.name)
        for key in slow:
            values = np.asarray(getattr(msg, key), dtype=float)
            if values.size == 0:
                continue
            if names and len(names) == values.size:
                for j, name in enumerate(names):
                    col = index.get(name)
                    if col is not None:
                        out[key][row, col] = values[j]
            else:
                k = min(values.size, len(names_ref))
                out[key][row, :k] = values[:k]
    return out


def _joint_names(msgs, preferred=('theta1', 'theta2')):
    """Return the reference joint order: the preferred names when present, else the first's."""
    for msg in msgs:
        names = list(msg.name)
        if names:
            if set(preferred) <= set(names):
                return list(preferred) + [n for n in names if n not in preferred]
            return names
    return list(preferred)


def _points(msgs, name):
    """Return the (N, 3) array of the Point/Vector3 field ``name`` of ``msgs``."""
    return np.array([(getattr(m, name).x, getattr(m, name).y, getattr(m, name).z)
                     for m in msgs], dtype=float).reshape(-1, 3)


def _controller_rows(msgs):
    """Stack ControllerState fields; per-joint arrays follow each message's joint_names."""
    out = {}
    n = len(msgs)
    if not n:
        return out, ['theta1', 'theta2']
    first = msgs[0]
    names_ref = list(first.joint_names) or ['theta1', 'theta2']
    if {'theta1', 'theta2'} <= set(names_ref):
        names_ref = ['theta1', 'theta2']
    # Rows whose joint order differs from the reference get their columns swapped.
    swap = np.array([list(m.joint_names) == names_ref[::-1] and names_ref[0] != names_ref[1]
                     for m in msgs], dtype=bool)
    for name in ('desired', 'measured', 'error', 'velocity', 'integral', 'derivative',
                 'torque', 'voltage', 'saturated'):
        if not hasattr(first, name):
            continue
        try:
            rows = np.array([getattr(m, name) for m in msgs], dtype=float).reshape(n, 2)
        except ValueError:
            rows = np.full((n, 2), np.nan)
        rows[swap] = rows[swap][:, ::-1]
        out[name] = rows.astype(bool) if name == 'saturated' else rows
    for name in ('target', 'end_effector', 'cartesian_error', 'force_commanded',
                 'force_rendered'):
        if hasattr(first, name):
            out[name] = _points(msgs, name)
    if hasattr(first, 'wall_penetration'):
        out['wall_penetration'] = np.array([m.wall_penetration for m in msgs], dtype=float)
    if hasattr(first, 'mode'):
        out['mode'] = np.array([m.mode for m in msgs], dtype=object)
    return out, names_ref


def _extract(topic, msgtype, msgs):
    """Turn the messages of one topic into arrays."""
    fields_ = {}
    names = []
    if msgtype == 'sensor_msgs/msg/JointState':
        names = _joint_names(msgs)
        fields_ = _joint_rows(msgs, names)
    elif msgtype == 'fivebar_msgs/msg/ControllerState':
        fields_, names = _controller_rows(msgs)
    elif msgtype == 'geometry_msgs/msg/PointStamped':
        fields_['point'] = _points(msgs, 'point')
    return fields_, names


def _describe_storage(path):
    if path.is_dir():
        files = [p.suffix for p in path.iterdir()]
        return 'sqlite3' if '.db3' in files else 'mcap' if '.mcap' in files else 'unknown'
    return {'.db3': 'sqlite3', '.mcap': 'mcap'}.get(path.suffix, 'unknown')


def _open_reader(path):
    """Open a rosbags reader on ``path`` or raise SessionError naming the problem."""
    if not path.exists():
        raise SessionError(f'{path}: no such bag (path does not exist)')
    if path.is_dir():
        if not (path / 'metadata.yaml').exists():
            storage = [p.name for p in path.iterdir() if p.suffix in ('.mcap', '.db3')]
            if not storage:
                raise SessionError(f'{path}: not a rosbag2 bag (no metadata.yaml and no '
                                   '.mcap/.db3 file)')
            path = path / storage[0]
    elif path.suffix not in ('.mcap', '.db3'):
        raise SessionError(f'{path}: not a rosbag2 bag (expected a bag directory, .mcap or '
                           '.db3 file)')
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises several types; all mean "cannot open"
        detail = ' '.join(str(exc).split()) or type(exc).__name__
        raise SessionError(f'{path}: truncated or unreadable bag ({detail})') from None
    return reader


def _store_for(connection, own):
    """Return a typestore that can decode ``connection``: ours, or the bag's own definition."""
    try:
        ours = own.hash_rihs01(connection.msgtype)
    except Exception:
        ours = None
    if ours is not None and (not connection.digest or connection.digest == ours):
        return own
    data = connection.msgdef.data if connection.msgdef else ''
    if not data:
        if ours is not None:
            return own
        raise SessionError(f'topic {connection.topic}: unknown type {connection.msgtype} and '
                           'no definition in the bag')
    store = get_typestore(Stores.ROS2_JAZZY)
    try:
        store.register(get_types_from_msg(data, connection.msgtype))
    except Exception as exc:
        raise SessionError(f'topic {connection.topic}: cannot parse the definition of '
                           f'{connection.msgtype} stored in the bag ({exc})') from None
    return store


def read_session(path, required=REQUIRED_TOPICS, topics=None):
    """
    Read a session bag into a :class:`Session` of numpy arrays.

    ``path`` is a bag directory (or its .mcap/.db3 file). ``required`` lists topics that must
    be present with at least one message. ``topics`` limits what is decoded (default: the
    :data:`SESSION_TOPICS` present). Raises :class:`SessionError` (one line) when the path is
    not a bag, the bag is empty, a required topic is missing or empty, or the storage file is
    truncated/unreadable.
    """
    path = Path(path)
    reader = _open_reader(path)
    try:
        by_topic = {c.topic: c for c in reader.connections}
        total = reader.message_count
        if not reader.connections or total == 0:
            raise SessionError(f'{path}: empty bag (no messages'
                               + (f'; topics {", ".join(sorted(by_topic))})' if by_topic
                                  else ', no topics)'))
        missing = [t for t in required if t not in by_topic]
        if missing:
            raise SessionError(f'{path}: missing topic{"s" if len(missing) > 1 else ""} '
                               f'{", ".join(missing)} (bag has '
                               f'{", ".join(sorted(by_topic)) or "no topics"})')
        wanted = [t for t in (topics or SESSION_TOPICS) if t in by_topic]
        own = typestore()
        stores = {t: _store_for(by_topic[t], own) for t in wanted}
        conns = [by_topic[t] for t in wanted]
        raw = {t: [] for t in wanted}
        recv = {t: [] for t in wanted}
        try:
            for conn, timestamp, data in reader.messages(connections=conns):
                msg = stores[conn.topic].deserialize_cdr(data, conn.msgtype)
                raw[conn.topic].append(msg)
                recv[conn.topic].append(timestamp)
        except SessionError:
            raise
        except Exception as exc:
            detail = ' '.join(str(exc).split()) or type(exc).__name__
            got = sum(len(v) for v in raw.values())
            raise SessionError(f'{path}: truncated or unreadable bag after {got} messages '
                               f'({detail})') from None
    finally:
        try:
            reader.close()
        except Exception:
            pass
    empty = [t for t in required if not raw.get(t)]
    if empty:
        raise SessionError(f'{path}: topic{"s" if len(empty) > 1 else ""} '
                           f'{", ".join(empty)} has no messages')
    data = {}
    warnings = []
    for topic in wanted:
        msgs = raw[topic]
        msgtype = by_topic[topic].msgtype
        r = np.asarray(recv[topic], dtype=np.int64)
        if msgs and hasattr(msgs[0], 'header'):
            stamp = np.array([_stamp_ns(m) for m in msgs], dtype=np.int64)
        else:
            stamp = np.zeros(len(msgs), dtype=np.int64)
        fields_, names = _extract(topic, msgtype, msgs)
        data[topic] = TopicData(topic, msgtype, stamp, r, fields_, names)
        if not msgs:
            warnings.append(f'topic {topic} has no messages')
    counts = {t: len(raw[t]) for t in wanted}
    return Session(path, _describe_storage(path), data, counts, warnings)
