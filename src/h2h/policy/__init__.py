"""PhysDex: flow-matching DiT action head with DS-HKC forward-kinematics losses.

Modules: ``config`` (typed config + YAML), ``encoders`` (VL encoders), ``dit`` (flow DiT),
``losses`` (flow matching, decoded joint losses, DS-HKC), ``modeling`` (``PhysDexPolicy``),
``train``, ``serve`` (ZeroMQ server/client), ``evaluate``.
SYNTHETIC chunk data: ``h2h.synthetic.policy_chunks``.
Heavy imports (torch) happen when a submodule is imported, not on ``import h2h.policy``.
"""
