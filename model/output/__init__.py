"""The output steps on the network's pose: sensed segments set to what the sensors measure
(sensed), the knees made hinges (hinge), the causal output filter, the forecast's anchor and
the still hold (smoothing), and the lag-free filter of a whole take (zerophase). Entry point:
``sensed.impose_sixd``, which PoseModel._output runs before the hinge and the filter."""
