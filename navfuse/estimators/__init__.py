"""Navigation estimators: one interface (:mod:`.base`), two backends (``eskf``, ``gtsam``)."""
