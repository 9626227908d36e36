# The paper's grid: 400 x 400 cells of 0.1 m (40 m around the robot), the rest as default.yaml.
# riskcvar-stream scans/ --kitti --mapping conf/mapping/paper.yaml: the shipped model's export
# for this grid (riskcvar.shipped); it was trained at 0.25 m cells (see docs/model-card.md).
grid: {size: 400, resolution: 0.1}
