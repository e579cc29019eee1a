"""GraspNet-style grasp labels: grippers, candidates, contacts, force closure, collision and
point-wise graspness (``kgdata grasp objects`` and ``kgdata grasp scenes``)."""
