# Scenario: wiping with the shipped force prior and the task's scripted corrective operator
# behind a HumanArbiter (takeover and release criteria: tasks/wiping_operator.py). Success
# with a takeover is not a success by R29; the results count takeovers separately.
task: wiping
controller: force_prior
operator: scripted
seed: 0
