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
