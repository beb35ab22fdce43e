"""ROS 2 without ROS: rmw_zenoh topics and rosbag recordings ↔ pft state (docs/ros2.md).

:mod:`.cdr` reads the mapped message types from CDR (rosbags the reference and fallback), :mod:`.mapping`
turns them into pft samples (one module for the live bridge and the bags), :mod:`.tf` composes tf frames,
:mod:`.rmw` builds rmw_zenoh keys, attachments and liveliness tokens, :mod:`.bags` reads demonstrations from
bags (:mod:`.columns`: a whole bag at once where the types allow) and writes mcap, :mod:`.bridge` is the live
process.
"""
