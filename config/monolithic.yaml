# The emulated machine with monolithic links in place of the joints' sheet packages (paper Eq. 12).
# Every package becomes a solid block of the same total thickness. Give it to the Y drives after the other
# params files, e.g.
#   ros2 run flexgantry_ros drive_emulator --ros-args -r __ns:=/y1 --params-file 1a.yaml --params-file 1a_truth.yaml \
#     --params-file monolithic.yaml
/**:
  ros__parameters:
    joints:
      monolithic: true
