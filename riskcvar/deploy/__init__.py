"""Deployment on a robot's own data: point cloud files and ROS bags in, risk costmaps out.

* ``riskcvar.deploy.sources``: a point cloud file and the sensor's pose -> a robot-frame cloud,
  without no-return (origin) and self-box points, counted;
* ``riskcvar.deploy.ground``: the ground near the robot, which checks (or, ``--level auto``,
  replaces) the sensor's height, roll and pitch;
* ``riskcvar.commands.bag_options``: the bag options of the commands (``riskcvar.io.rosbag``
  reads the bags);
* ``riskcvar.deploy.predictor``: a checkpoint (.ckpt) or an exported ONNX file -> VaR / CVaR
  of the mapping pipeline's features, with the mapping config the model was trained on;
* ``riskcvar.deploy.robot``: the robot of the handcrafted baseline -- the model's recorded
  one unless ``--cost`` names another (with a warning);
* ``riskcvar.deploy.risk_maps``: a robot-frame cloud's costmaps at one or several alphas, the
  cloud mapped once (``risk_costmaps``; ``risk_costmap`` for one alpha);
* ``riskcvar.commands.costmap``: the ``riskcvar-costmap`` command (npz + PNG);
* ``riskcvar.deploy.stream``: ``CostmapStream`` (the model loaded once, a costmap per cloud);
  ``stream_command`` (its inputs in ``stream_inputs``): the ``riskcvar-stream`` command over a
  directory of scans or a bag's whole time range (npz files, an output bag of OccupancyGrid /
  GridMap messages: ``riskcvar.deploy.ros_out``);
* ``riskcvar.commands.export``: the ``riskcvar-export`` command (checkpoint -> ONNX).

A bag becomes a training dataset with ``riskcvar-import-bag`` (``riskcvar.data.bag_import``).
"""
