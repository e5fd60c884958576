# Scenario: ring_on_peg with the shipped force prior and the task's scripted corrective operator
# behind a HumanArbiter (takeover and release criteria: tasks/insertion_operator.py). Success
# with a takeover is not a success by R29; the results count takeovers separately.
task: ring_on_peg
controller: force_prior
operator: scripted
seed: 0
