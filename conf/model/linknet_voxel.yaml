# LinkNet with a VGG19 encoder on the 0.5 m voxel grid, sized to train on 2 CPU cores (VGG19
# widths x 0.25: 16 .. 128 channels; riskcvar.models.linknet.LinkNetConfig's defaults).
# A model file holds only what differs from riskcvar.models.costmap_net.ModelConfig (build:
# riskcvar.models.build_model, which takes the data's VoxelSpec for the input channels).
backbone: linknet_voxel
support: [0.0, 1.0]   # var_cvar projects VaR/CVaR onto the costs' range (null: unbounded; see ModelConfig)
atom_snap: 0.06       # and a VaR within 0.06 of 0 or 1 onto the atom (chosen on the validation split)
