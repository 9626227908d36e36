# riskcvar.conf_schemas.PathsConfig's defaults: data and logs under the working directory
# (root_dir: .), each run's files in Hydra's output directory. Set only what differs.
