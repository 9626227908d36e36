"""Deployment on a robot's own data: point cloud files and ROS bags in, risk costmaps out.

* ``riskcvar.deploy.sources``: a point cloud file and the sensor's pose -> a robot-frame cloud;
* ``riskcvar.deploy.rosbag``: a ROS1 / ROS2 bag (PointCloud2 + odometry) -> scan windows
  aggregated in the robot frame, as the simulator's samples are;
* ``riskcvar.deploy.predictor``: a checkpoint (.ckpt) or an exported ONNX file -> VaR / CVaR
  of the mapping pipeline's features, with the mapping config the model was trained on;
* ``riskcvar.deploy.costmap``: the ``riskcvar-costmap`` command (npz + PNG);
* ``riskcvar.deploy.export``: the ``riskcvar-export`` command (checkpoint -> ONNX);
* ``riskcvar.deploy.bag_import``: the ``riskcvar-import-bag`` command (bag -> dataset).
"""
