"""PhysDex: flow-matching DiT action head with DS-HKC forward-kinematics losses; training, serving, evaluation."""
