# How riskcvar-import-bag turns a ROS bag into dataset samples: riskcvar.data.bag_import.
# BagImportConfig's defaults (one sample every 2 s of 2 s of scans, every 2nd scan, K = 1: the
# paper's label, the handcrafted mean cost of the map). A file given with
# `riskcvar-import-bag --config FILE` holds only what differs (units: m, s, rad, degrees), e.g.
#   bag: {cloud_topic: /velodyne_points, base_height: 0.3}
#   label_draws: 8
# its command-line options override it.
