# Scenario: ring_on_peg with the shipped force prior and the task's scripted corrective operator
# behind a HumanArbiter (takeover and release criteria: tasks/*_operator.py). Success with a
# takeover is not a success by R29; the results count takeovers separately. This is the
# scenario of forcerft online --task ring_on_peg. Every other key keeps its default
# (diagrams/ring_on_peg.yaml lists them).
task: ring_on_peg
controller: force_prior
operator:
  kind: scripted
