"""TopoCap stage I: batched elastic FK/IK, the topology-agnostic Graph CVAE, its training, metrics and retargeting."""
