"""
Instrument models of the nfodd rig (no ROS imports in the cores).

``ldv`` models the two laser Doppler vibrometers (beam 1 on the slider, beam 2 on the
disk) and the A/D card that samples their displacement outputs at 10 kHz.
"""
