# Scenario: plug_insertion with the shipped force prior and the task's scripted corrective operator
# behind a HumanArbiter (takeover and release criteria: tasks/*_operator.py). Success with a
# takeover is not a success by R29; the results count takeovers separately. This is the
# scenario of forcerft online --task plug_insertion. Every other key keeps its default
# (diagrams/plug_insertion.yaml lists them).
task: plug_insertion
controller: force_prior
operator:
  kind: scripted
