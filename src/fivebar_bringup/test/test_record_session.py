"""Process tests of the installed record_session executable (needs the built workspace)."""

import json
import os
import signal
import time

from ament_index_python.packages import get_package_share_directory
from fivebar_testing import harness as testing
import numpy as np
import pytest
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader

from fivebar_bringup import bagio

RATE = 200.0
DURATION = 10.0


@pytest.fixture(scope='module')
def ros():
    """Give the module its own ROS domain and an rclpy node publishing the test topics."""
    testing.setup_test_domain()
    import rclpy
    rclpy.init()
    node = rclpy.create_node('record_session_test_publisher')
    yield node
    node.destroy_node()
    rclpy.shutdown()


def start_recorder(proc, bag, *extra):
    """Start record_session writing ``bag``; wait for its start line."""
    proc.start('fivebar_bringup', 'record_session', args=['-o', str(bag), *extra])
    assert proc.wait_for_log('record_session: recording to', 20), proc.log()


def wait_matched(node, publishers, timeout=20.0):
    """Spin until every publisher has a matched subscription (the recorder subscribed)."""
    ok = testing.spin_until(node, lambda: all(p.get_subscription_count() >= 1
                                              for p in publishers), timeout)
    assert ok, 'record_session did not subscribe in time'


def publish_session(node, pub_js, pub_cs, rate=RATE, duration=DURATION):
    """Publish JointState and ControllerState at ``rate`` for ``duration`` s; return count."""
    from fivebar_msgs.msg import ControllerState
    from sensor_msgs.msg import JointState
    n = int(round(rate * duration))
    period = 1.0 / rate
    start = time.monotonic()
    for i in range(n):
        due = start + i * period
        while True:
            left = due - time.monotonic()
            if left <= 0:
                break
            time.sleep(min(left, 0.002))
        stamp = node.get_clock().now().to_msg()
        js = JointState()
        js.header.stamp = stamp
        js.name = ['theta1', 'theta2']
        js.position = [1.5, float(i)]
        js.velocity = [0.0, 0.0]
        pub_js.publish(js)
        cs = ControllerState()
        cs.header.stamp = stamp
        cs.mode = 'position'
        cs.joint_names = ['theta1', 'theta2']
        cs.measured = [1.5, float(i)]
        cs.target.x, cs.target.y = 0.04, 0.0731
        pub_cs.publish(cs)
    return n


def check_bag(bag, sent, topics=(bagio.JOINT_STATES, bagio.CONTROLLER_STATE)):
    """Assert counts within 1 %, monotonic stamps, and that rosbags' reader opens the bag."""
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        last = {}
        for conn, timestamp, _ in reader.messages():
            assert timestamp >= last.get(conn.topic, 0), f'{conn.topic}: bag time went back'
            last[conn.topic] = timestamp
    session = bagio.read_session(bag)
    for topic in topics:
        got = session.counts[topic]
        assert counts[topic] == got
        assert abs(got - sent) <= 0.01 * sent, f'{topic}: {got} of {sent} recorded'
        data = session.get(topic)
        assert np.all(np.diff(data.stamp_ns) > 0), f'{topic}: header stamps not monotonic'
        assert np.all(np.diff(data.recv_ns) >= 0), f'{topic}: receive times not monotonic'
        seq = (data.position if topic == bagio.JOINT_STATES else data.measured)[:, 1]
        assert np.all(np.diff(seq) > 0), f'{topic}: messages out of order'
    return session


def make_publishers(node, qos=None):
    """Create JointState/ControllerState publishers with ``ros2 topic pub``'s reliable QoS."""
    from fivebar_msgs.msg import ControllerState
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    qos = qos or QoSProfile(depth=10)
    return (node.create_publisher(JointState, bagio.JOINT_STATES, qos),
            node.create_publisher(ControllerState, bagio.CONTROLLER_STATE, qos))


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_every_message_reaches_the_bag(ros, tmp_path, sig):
    """200 Hz for 10 s on two topics, stopped by a signal: all recorded, bag closed cleanly."""
    bag = tmp_path / 'session'
    pub_js, pub_cs = make_publishers(ros)
    try:
        with testing.NodeProcess(f'record_session_{sig.name}') as proc:
            start_recorder(proc, bag)
            wait_matched(ros, (pub_js, pub_cs))
            sent = publish_session(ros, pub_js, pub_cs)
            time.sleep(1.0)
            rc = proc.stop(sig, timeout=20.0)
            log = proc.log()
            assert not proc.killed and rc == 0, log
    finally:
        ros.destroy_publisher(pub_js)
        ros.destroy_publisher(pub_cs)
    assert f'record_session: wrote {bag}' in log, log
    assert (bag / 'metadata.yaml').exists()
    session = check_bag(bag, sent)
    last = log.strip().splitlines()[-1]
    total = sum(session.counts.values())
    assert last.startswith(f'record_session: wrote {bag} ({total} messages: '), log
    assert f'{bagio.JOINT_STATES} {session.counts[bagio.JOINT_STATES]}' in last
    assert session.storage == 'mcap'


def test_qos_adapts_to_publishers_and_sqlite3(ros, tmp_path):
    """Best-effort publishers are recorded; a latched target published before is picked up."""
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub_t = ros.create_publisher(PointStamped, bagio.TARGET, latched)
    target = PointStamped()
    target.header.frame_id = 'fivebar_base'
    target.point.x, target.point.y = 0.04, 0.0731
    pub_t.publish(target)   # before the recorder exists: only transient local gets it
    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    pub_js, pub_cs = make_publishers(ros, best_effort)
    bag = tmp_path / 'session_sqlite'
    try:
        with testing.NodeProcess('record_session_qos') as proc:
            start_recorder(proc, bag, '--storage', 'sqlite3')
            wait_matched(ros, (pub_js, pub_cs, pub_t))
            sent = publish_session(ros, pub_js, pub_cs, duration=2.0)
            time.sleep(1.0)
            rc = proc.stop(signal.SIGINT, timeout=20.0)
            log = proc.log()
            assert not proc.killed and rc == 0, log
    finally:
        for pub in (pub_js, pub_cs, pub_t):
            ros.destroy_publisher(pub)
    assert 'best_effort/volatile' in log and 'reliable/transient_local' in log, log
    session = check_bag(bag, sent)
    assert session.storage == 'sqlite3'
    assert session.counts[bagio.TARGET] == 1
    np.testing.assert_allclose(session.target.point[0, :2], [0.04, 0.0731])
    with Reader(bag) as reader:
        conns = {c.topic: c for c in reader.connections}
    offered = conns[bagio.JOINT_STATES].ext.offered_qos_profiles
    assert [q.reliability for q in offered] == [QosReliability.BEST_EFFORT]
    offered_t = conns[bagio.TARGET].ext.offered_qos_profiles
    # DDS discovery carries reliability and durability, not history/depth (rosbag2 writes
    # history 'unknown', depth 0 for such profiles too).
    assert offered_t[0].durability == QosDurability.TRANSIENT_LOCAL
    assert offered_t[0].reliability == QosReliability.RELIABLE


def test_type_hash_matches_rosidl():
    """The ControllerState registered from the .msg file hashes as rosidl's generated type."""
    share = get_package_share_directory('fivebar_msgs')
    with open(os.path.join(share, 'msg', 'ControllerState.json'), encoding='utf-8') as stream:
        doc = json.load(stream)
    rosidl = {h['type_name']: h['hash_string'] for h in doc['type_hashes']}
    assert bagio.type_hash('fivebar_msgs/msg/ControllerState') == \
        rosidl['fivebar_msgs/msg/ControllerState']


def test_bad_output_path_exits_with_2(ros, tmp_path):
    """An output path that exists already is refused with a one-line error and exit code 2."""
    (tmp_path / 'exists').mkdir()
    with testing.NodeProcess('record_session_bad') as proc:
        proc.start('fivebar_bringup', 'record_session', args=['-o', str(tmp_path / 'exists')])
        assert testing.wait_for(lambda: not proc.alive(), 20)
        assert proc.returncode == 2, proc.log()
        assert 'cannot create the bag' in proc.log()


def test_adapted_qos_rules():
    """Reliable unless a publisher is best effort; transient local only if all are."""
    from rclpy.qos import DurabilityPolicy as D, QoSProfile, ReliabilityPolicy as R
    from fivebar_bringup.record_session import adapted_qos, qos_to_rosbags

    def prof(r, d):
        return QoSProfile(depth=10, reliability=r, durability=d)
    q = adapted_qos([])
    assert (q.reliability, q.durability, q.depth) == (R.RELIABLE, D.VOLATILE, 1000)
    q = adapted_qos([prof(R.RELIABLE, D.TRANSIENT_LOCAL), prof(R.BEST_EFFORT, D.VOLATILE)], 50)
    assert (q.reliability, q.durability, q.depth) == (R.BEST_EFFORT, D.VOLATILE, 50)
    q = adapted_qos([prof(R.RELIABLE, D.TRANSIENT_LOCAL)] * 2)
    assert (q.reliability, q.durability) == (R.RELIABLE, D.TRANSIENT_LOCAL)
    rb = qos_to_rosbags(prof(R.BEST_EFFORT, D.TRANSIENT_LOCAL))
    assert rb.reliability == QosReliability.BEST_EFFORT
    assert rb.durability == QosDurability.TRANSIENT_LOCAL and rb.depth == 10


def test_command_line_validation():
    """Bad options are refused by the parser."""
    from fivebar_bringup.record_session import parse_args
    args = parse_args(['/a', '/b', '-o', 'x', '--storage', 'sqlite3'])
    assert args.topics == ['/a', '/b'] and args.output == 'x' and args.storage == 'sqlite3'
    for bad in (['--depth', '0'], ['--duration', '-1'], ['--storage', 'rosbag1'],
                ['--polling-interval', '0']):
        with pytest.raises(SystemExit):
            parse_args(bad)


def test_resubscribes_when_a_best_effort_publisher_joins(ros, tmp_path):
    """A reliable subscription is replaced by a best-effort one when such a publisher joins."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    reliable = ros.create_publisher(JointState, bagio.JOINT_STATES, QoSProfile(depth=10))
    bag = tmp_path / 'resub'
    best = None
    try:
        with testing.NodeProcess('record_session_resub') as proc:
            start_recorder(proc, bag, bagio.JOINT_STATES, '--duration', '60')
            wait_matched(ros, (reliable,))
            best = ros.create_publisher(JointState, bagio.JOINT_STATES,
                                        QoSProfile(depth=10,
                                                   reliability=ReliabilityPolicy.BEST_EFFORT))
            assert proc.wait_for_log('re-subscribing with best_effort', 20), proc.log()
            wait_matched(ros, (reliable, best))
            time.sleep(0.5)
            for i in range(50):
                for pub, pos in ((reliable, 1.0), (best, 2.0)):
                    msg = JointState()
                    msg.header.stamp = ros.get_clock().now().to_msg()
                    msg.name = ['theta1', 'theta2']
                    msg.position = [pos, float(i)]
                    pub.publish(msg)
                time.sleep(0.005)
            time.sleep(1.0)
            assert proc.stop(signal.SIGINT, timeout=20.0) == 0, proc.log()
    finally:
        ros.destroy_publisher(reliable)
        if best is not None:
            ros.destroy_publisher(best)
    session = bagio.read_session(bag, required=(bagio.JOINT_STATES,))
    pos = session.joint_states.position[:, 0]
    assert np.sum(pos == 1.0) >= 49 and np.sum(pos == 2.0) >= 49


# --------------------------------------------------------------------------- late publishers
def joint_state_msg(node, i):
    """Return a JointState of sample ``i`` stamped now."""
    from sensor_msgs.msg import JointState
    msg = JointState()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.name = ['theta1', 'theta2']
    msg.position = [1.5, float(i)]
    return msg


def target_msg(node, x, y):
    """Return a PointStamped target at (x, y) stamped now."""
    from geometry_msgs.msg import PointStamped
    msg = PointStamped()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.header.frame_id = 'fivebar_base'
    msg.point.x, msg.point.y = float(x), float(y)
    return msg


class JointStateStream:
    """Publish /joint_states from ``node``'s timer (runs while the node is spun)."""

    def __init__(self, node, period=0.01):
        """Create the publisher (``ros2 topic pub``'s QoS) and the timer."""
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState
        self.node = node
        self.sent = 0
        self.pub = node.create_publisher(JointState, bagio.JOINT_STATES, QoSProfile(depth=10))
        self.timer = node.create_timer(period, self._tick)

    def _tick(self):
        """Publish one sample."""
        self.pub.publish(joint_state_msg(self.node, self.sent))
        self.sent += 1

    def wait_recorded(self, count=20, timeout=20.0):
        """Spin until the recorder has matched and ``count`` samples went out since then."""
        assert testing.spin_until(self.node, lambda: self.pub.get_subscription_count() >= 1,
                                  timeout), 'record_session did not subscribe /joint_states'
        start = self.sent
        assert testing.spin_until(self.node, lambda: self.sent >= start + count, timeout)

    def close(self):
        """Destroy the timer and the publisher."""
        self.node.destroy_timer(self.timer)
        self.node.destroy_publisher(self.pub)


def publish_reliably(node, pub, msgs, matched=1, timeout=20.0):
    """
    Publish ``msgs`` once ``pub`` has ``matched`` subscriptions; wait until all acknowledged.

    Volatile messages reach only readers matched when they are sent; reliable readers that
    have matched acknowledge them (``wait_for_all_acked``), so nothing here depends on timing.
    """
    from rclpy.duration import Duration
    assert testing.spin_until(node, lambda: pub.get_subscription_count() >= matched, timeout), \
        f'{pub.topic_name}: no subscription of the recorder matched'
    for msg in msgs:
        pub.publish(msg)
    assert pub.wait_for_all_acked(Duration(seconds=timeout)), \
        f'{pub.topic_name}: not acknowledged'


def recorder_subscriptions(node, topic):
    """Return the (reliability, durability) of record_session's subscriptions of ``topic``."""
    return sorted((i.qos_profile.reliability.name, i.qos_profile.durability.name)
                  for i in node.get_subscriptions_info_by_topic(topic)
                  if i.node_name == 'record_session')


def stop_and_read(proc, bag):
    """SIGINT the recorder; return (its log, the session read back)."""
    rc = proc.stop(signal.SIGINT, timeout=20.0)
    log = proc.log()
    assert not proc.killed and rc == 0, log
    return log, bagio.read_session(bag, required=())


def test_target_publisher_appearing_later_is_recorded(ros, tmp_path):
    """A /fivebar/target publisher first seen while the joint states are recorded is recorded."""
    from rclpy.qos import QoSProfile
    from geometry_msgs.msg import PointStamped
    bag = tmp_path / 'late'
    stream = JointStateStream(ros)
    pub_t = None
    targets = [(0.04, 0.0731), (0.05, 0.08), (0.03, 0.09)]
    try:
        with testing.NodeProcess('record_session_late') as proc:
            start_recorder(proc, bag)
            stream.wait_recorded()
            pub_t = ros.create_publisher(PointStamped, bagio.TARGET, QoSProfile(depth=10))
            publish_reliably(ros, pub_t, [target_msg(ros, x, y) for x, y in targets])
            stream.wait_recorded(count=5)
            log, session = stop_and_read(proc, bag)
    finally:
        stream.close()
        if pub_t is not None:
            ros.destroy_publisher(pub_t)
    assert session.counts.get(bagio.TARGET) == len(targets), log
    np.testing.assert_allclose(session.target.point[:, :2], targets)
    assert session.counts[bagio.JOINT_STATES] > 0
    assert f'{bagio.TARGET} not recorded' not in log, log


def test_publish_once_target_is_recorded(ros, tmp_path):
    """
    A ``ros2 topic pub --once`` target in a running session reaches the bag.

    ``ros2 topic pub --once`` waits for one matching subscription (the controller's, which
    is there already), publishes one message and exits: a recorder that subscribes only on
    seeing the publisher in the graph is too late (or never sees it). Here this process's own
    subscription stands in for the controller; the publisher lives until every reader it had
    matched acknowledged the message, and not a moment longer.
    """
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import QoSProfile
    bag = tmp_path / 'once'
    stream = JointStateStream(ros)
    heard = []
    controller = ros.create_subscription(PointStamped, bagio.TARGET, heard.append, 10)
    try:
        with testing.NodeProcess('record_session_once') as proc:
            start_recorder(proc, bag)
            stream.wait_recorded()
            # Condition only: with a recorder that subscribes on a publisher's appearance this
            # times out, and the message below is lost.
            testing.spin_until(ros, lambda: ros.count_subscribers(bagio.TARGET) >= 2, 20.0)
            pub = ros.create_publisher(PointStamped, bagio.TARGET, QoSProfile(depth=10))
            publish_reliably(ros, pub, [target_msg(ros, 0.04, 0.0731)], matched=1)
            ros.destroy_publisher(pub)
            assert testing.spin_until(ros, lambda: heard, 20.0)
            stream.wait_recorded(count=5)
            log, session = stop_and_read(proc, bag)
    finally:
        stream.close()
        ros.destroy_subscription(controller)
    assert session.counts.get(bagio.TARGET) == 1, log
    np.testing.assert_allclose(session.target.point[0, :2], [0.04, 0.0731])
    assert f'{bagio.TARGET} not recorded' not in log, log


def test_publisher_comes_goes_and_comes_back_with_another_qos(ros, tmp_path):
    """
    Publishers that come and go, with other QoS: every message once, the QoS adapted each time.

    The recorder is subscribed before any publisher exists. A reliable/volatile publisher
    sends two targets and leaves; a latched (transient local) one sends two (the recorder
    re-subscribes transient local); a volatile one joins (the recorder steps down to volatile),
    sends one and leaves (back to transient local: the latched history is delivered again and
    must not be written twice).
    """
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import DurabilityPolicy, QoSProfile
    bag = tmp_path / 'comes_and_goes'
    volatile = QoSProfile(depth=10)
    latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    sent = [(0.01, 0.07), (0.02, 0.07), (0.03, 0.08), (0.04, 0.08), (0.05, 0.09)]

    def wait_resubscribed(qos_text, before):
        """Wait for one more 're-subscribing with <qos_text>' line than ``before``."""
        text = f're-subscribing with {qos_text}'
        assert testing.spin_until(ros, lambda: proc.log().count(text) > before, 20.0), \
            proc.log()

    def only(reliability, durability):
        """Wait until the recorder has exactly one subscription, with this QoS."""
        assert testing.spin_until(
            ros, lambda: recorder_subscriptions(ros, bagio.TARGET) == [
                (reliability, durability)], 20.0), \
            f'{recorder_subscriptions(ros, bagio.TARGET)}\n{proc.log()}'

    pubs = []
    try:
        with testing.NodeProcess('record_session_comes_goes') as proc:
            start_recorder(proc, bag, bagio.TARGET, '--duration', '120')
            only('RELIABLE', 'VOLATILE')   # subscribed with no publisher yet
            first = ros.create_publisher(PointStamped, bagio.TARGET, volatile)
            pubs.append(first)
            publish_reliably(ros, first, [target_msg(ros, *p) for p in sent[:2]])
            ros.destroy_publisher(pubs.pop())

            before = proc.log().count('re-subscribing with reliable/transient_local')
            latch = ros.create_publisher(PointStamped, bagio.TARGET, latched)
            pubs.append(latch)
            publish_reliably(ros, latch, [target_msg(ros, *p) for p in sent[2:4]])
            wait_resubscribed('reliable/transient_local', before)
            only('RELIABLE', 'TRANSIENT_LOCAL')

            before = proc.log().count('re-subscribing with reliable/volatile')
            joined = ros.create_publisher(PointStamped, bagio.TARGET, volatile)
            pubs.append(joined)
            wait_resubscribed('reliable/volatile', before)
            publish_reliably(ros, joined, [target_msg(ros, *sent[4])])
            before = proc.log().count('re-subscribing with reliable/transient_local')
            ros.destroy_publisher(pubs.pop())

            wait_resubscribed('reliable/transient_local', before)
            only('RELIABLE', 'TRANSIENT_LOCAL')
            publish_reliably(ros, latch, [])   # its history has reached the new subscription
            log, session = stop_and_read(proc, bag)
    finally:
        for pub in pubs:
            ros.destroy_publisher(pub)
    np.testing.assert_allclose(session.target.point[:, :2], sent, err_msg=log)
    last = log.strip().splitlines()[-1]
    assert last.endswith(f'({len(sent)} messages: {bagio.TARGET} {len(sent)})'), log
