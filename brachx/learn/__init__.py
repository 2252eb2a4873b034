"""Learning: the grasp regressor (:mod:`~brachx.learn.grasp_net`) and GAIL for the swing
policy (:mod:`brachx.learn.gail`)."""
