"""The hand-made three-window, two-step fixture shared by the metric tests.

``MEAN`` and ``TRUTH`` are ``(3, 2, 2)``, ``COV`` is ``(3, 2, 2, 2)``; the
golden values in the tests are derived by hand from these numbers.
"""

import numpy as np

MEAN = np.array([
    [[0.0, 0.0], [1.0, 0.0]],
    [[0.0, 0.0], [0.0, 0.0]],
    [[1.0, 1.0], [2.0, 2.0]],
])
TRUTH = np.array([
    [[3.0, 4.0], [1.0, 5.0]],
    [[0.0, 3.0], [0.0, 0.2]],
    [[1.0, 1.0], [5.0, -2.0]],
])
COV = np.array([
    [np.diag([1.0, 4.0]), np.diag([1.0, 4.0])],
    [np.diag([1.0, 1.0]), np.diag([4.0, 0.25])],
    [np.diag([1.0, 1.0]), np.array([[9.0, 8.5], [8.5, 16.0]])],
])
