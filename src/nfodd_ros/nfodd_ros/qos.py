"""QoS profiles of the nfodd graph's topics (publishers and subscribers use the same ones)."""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Depth of the per-sample topics' history: several times the plant's flow window.
SAMPLE_QOS_DEPTH = 10000
#: Per-sample Float64 topics: reliable (REP 2003: best-effort sensor-data subscribers still
#: match), deep enough to hold the flow-control window several times over.
SAMPLE_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                        depth=SAMPLE_QOS_DEPTH, durability=DurabilityPolicy.VOLATILE)
#: Setpoint input topic (default QoS).
SETPOINT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                          depth=10, durability=DurabilityPolicy.VOLATILE)
#: Weight snapshots (publishers): reliable, the last 100 kept for late joiners.
WEIGHTS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                         depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Flow credit (recorder -> plant): only the latest matters.
CREDIT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                        depth=10, durability=DurabilityPolicy.VOLATILE)
