# An action of an adaptive loop's divergence guard (nfodd_aic.guard), published by the loop's
# node (inverse_controller, adaptive_modeler) on a latched topic: once at the start (action
# "initial") and once per action, with the sample it was taken at.
uint64 sample_index      # the sample the action was taken at
string action            # initial, freeze (adaptation stopped, last good weights restored), recovered, disable (the adaptive loop switched off) or reset (its reset service while frozen or off: the guard starts over)
string state             # the guard's state after the action: ok, frozen or off
string reason            # why, one line
