"""``keyboard_teleop``: drive the leader from a terminal (publishes ``leader/cmd_twist``).

Usage (next to ``leader_teleop`` started with ``-p teleop:=true -p mode:=realtime``)::

    python -m leader_sim.keyboard_teleop [--speed 0.1] [--angular 0.3] [--frame world|tool]

Keys set a latched velocity, published as ``geometry_msgs/TwistStamped`` at 20 Hz (so the
leader's command timeout only stops the arm when this client is gone)::

    w/s  +x/-x     a/d  +y/-y     r/f  +z/-z       (linear, --speed m/s)
    i/k  +rx/-rx   j/l  +ry/-ry   u/o  +rz/-rz     (angular, --angular rad/s)
    space  stop    q  quit
"""

from __future__ import annotations

import argparse
import select
import sys
import termios
import time
import tty

LINEAR = {'w': (0, 1.0), 's': (0, -1.0), 'a': (1, 1.0), 'd': (1, -1.0), 'r': (2, 1.0),
          'f': (2, -1.0)}
ANGULAR = {'i': (0, 1.0), 'k': (0, -1.0), 'j': (1, 1.0), 'l': (1, -1.0), 'u': (2, 1.0),
           'o': (2, -1.0)}


def apply_key(key: str, lin: list[float], ang: list[float], speed: float,
              angular: float) -> bool:
    """Update the latched twist for one key; False for quit."""
    if key == 'q':
        return False
    if key == ' ':
        lin[:] = [0.0, 0.0, 0.0]
        ang[:] = [0.0, 0.0, 0.0]
    elif key in LINEAR:
        axis, sign = LINEAR[key]
        lin[:] = [0.0, 0.0, 0.0]
        lin[axis] = sign * speed
    elif key in ANGULAR:
        axis, sign = ANGULAR[key]
        ang[:] = [0.0, 0.0, 0.0]
        ang[axis] = sign * angular
    return True


def main(argv: list[str] | None = None) -> int:
    """Read keys, publish the twist at 20 Hz until 'q' or Ctrl-C."""
    import rclpy
    from geometry_msgs.msg import TwistStamped

    from cell import topics
    from cell.qos import qos_for

    ap = argparse.ArgumentParser(prog='keyboard_teleop', description=__doc__.splitlines()[0])
    ap.add_argument('--speed', type=float, default=0.1, help='linear speed [m/s]')
    ap.add_argument('--angular', type=float, default=0.3, help='angular speed [rad/s]')
    ap.add_argument('--frame', choices=('world', 'tool'), default='world')
    args, ros_args = ap.parse_known_args(argv)
    rclpy.init(args=[sys.argv[0], *ros_args])
    node = rclpy.create_node('keyboard_teleop')
    pub = node.create_publisher(TwistStamped, topics.LEADER_CMD_TWIST,
                                qos_for(topics.LEADER_CMD_TWIST))
    lin, ang = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    print(__doc__.split('::')[-1].rstrip(), flush=True)
    fd = sys.stdin.fileno()
    old = termios.tcgetattr(fd) if sys.stdin.isatty() else None
    try:
        if old is not None:
            tty.setcbreak(fd)
        running = True
        next_pub = time.monotonic()
        while running and rclpy.ok():
            ready, _, _ = select.select([sys.stdin], [], [], 0.05)
            if ready:
                key = sys.stdin.read(1)
                if not key:
                    break
                running = apply_key(key.lower(), lin, ang, args.speed, args.angular)
                print(f'\rlinear {lin} m/s, angular {ang} rad/s      ', end='', flush=True)
            if time.monotonic() >= next_pub:
                msg = TwistStamped()
                msg.header.stamp = node.get_clock().now().to_msg()
                msg.header.frame_id = args.frame
                msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = lin
                msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z = ang
                pub.publish(msg)
                next_pub += 0.05
    except KeyboardInterrupt:
        pass
    finally:
        if old is not None:
            termios.tcsetattr(fd, termios.TCSADRAIN, old)
        print()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
