# The PartialConv U-Net on the BEV features, sized to train on 2 CPU cores at 160 x 160:
# riskcvar.models.costmap_net.ModelConfig's defaults (5 levels of 16 .. 128 channels, the
# paper's 7, 5, 5, 3 encoder kernels; riskcvar.models.unet.PConvUNetConfig), the cvar head.
# A model file holds only what differs (build: riskcvar.models.build_model).
support: [0.0, 1.0]   # var_cvar projects VaR/CVaR onto the costs' range (null: unbounded; see ModelConfig)
atom_snap: 0.06       # and a VaR within 0.06 of 0 or 1 onto the atom (chosen on the validation split)
