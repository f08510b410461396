"""File formats and links: rosbag2 bags, ROS 2 params files, laser exports, the ADS link to the controller, and the
calibration run over a recorded bag (bag_calibration); safe reads and writes are `flexgantry_ros.core.files`."""
