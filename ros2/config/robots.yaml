# TurtleBot3 namespaces of a momentctl swarm: robot i of an export (topic /tb3_<i>/cmd_vel) runs
#   ros2 launch turtlebot3_bringup robot.launch.py namespace:=tb3_<i>
# `momentctl export-ros2 --out DIR` writes DIR/robots.yaml with the same entries plus each robot's
# start pose; this file is the default for ten robots.
format: momentctl.ros2.robots
version: 1
robots:
  - namespace: tb3_0
    cmd_vel: /tb3_0/cmd_vel
    odom: /tb3_0/odom
  - namespace: tb3_1
    cmd_vel: /tb3_1/cmd_vel
    odom: /tb3_1/odom
  - namespace: tb3_2
    cmd_vel: /tb3_2/cmd_vel
    odom: /tb3_2/odom
  - namespace: tb3_3
    cmd_vel: /tb3_3/cmd_vel
    odom: /tb3_3/odom
  - namespace: tb3_4
    cmd_vel: /tb3_4/cmd_vel
    odom: /tb3_4/odom
  - namespace: tb3_5
    cmd_vel: /tb3_5/cmd_vel
    odom: /tb3_5/odom
  - namespace: tb3_6
    cmd_vel: /tb3_6/cmd_vel
    odom: /tb3_6/odom
  - namespace: tb3_7
    cmd_vel: /tb3_7/cmd_vel
    odom: /tb3_7/odom
  - namespace: tb3_8
    cmd_vel: /tb3_8/cmd_vel
    odom: /tb3_8/odom
  - namespace: tb3_9
    cmd_vel: /tb3_9/cmd_vel
    odom: /tb3_9/odom
