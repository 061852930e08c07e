"""
Adaptive inverse control (paper section 3, figure 4) of the nfodd flying height.

``nlms`` holds the tapped-delay-line FIR filters adapted by LMS / normalised LMS
(eq. 10, 12-13, 40-41); ``training`` the persistently exciting identification signals
(0-2 s in the paper). The adaptive modeler and inverse controller build on them. Core
modules import numpy, scipy and numba only; ``*_node.py`` modules wrap them in rclpy.
"""
