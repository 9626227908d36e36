"""Scripts behind the paper's figures and one-off studies, run from the checkout's root as
``python -m experiments.<name>`` (``make toy``, ``make figure-dataset``, ``make figure-kitti``);
the product's own features live in the ``riskcvar`` package."""
