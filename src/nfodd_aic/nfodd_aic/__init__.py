# Copyright 2026 nfodd maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Adaptive inverse control (paper section 3, figure 4) of the nfodd flying height.

``nlms`` holds the tapped-delay-line FIR filters adapted by LMS / normalised LMS
(eq. 10, 12-13, 40-41); ``training`` the persistently exciting identification signals
(0-2 s in the paper). The adaptive modeler and inverse controller build on them. Core
modules import numpy, scipy and numba only; ``*_node.py`` modules wrap them in rclpy.
"""
