# @package _global_
# Each robot on its own observation and the messages it receives: range, loss and latency.
name: decentralised
title: "Decentralised execution: range, message loss, latency"
description: >-
  Do the centrally trained policies still work when each robot computes its own action from
  what it receives (`afor_trl.decentralised`)? A wedge of 5. "as trained": one computation for
  the team (radius graph of 2 m); the others: each robot on its own observation and its
  teammates' messages, R the radio's range, drop the probability that a message is lost,
  delay the steps (50 ms each) a message takes.
report: study
methods: [afor, dgnn]
formations: [wedge]
corridors: [narrowing, random]
sizes: [5]
conditions:
  - {name: "as trained (central)"}
  - {execution: decentralised}
  - {execution: decentralised, comm_radius: 1.0}
  - {execution: decentralised, comm_radius: 0.6}
  - {execution: decentralised, message_drop: 0.25}
  - {execution: decentralised, message_drop: 0.5}
  - {execution: decentralised, message_drop: 0.9}
  - {execution: decentralised, message_delay: 2}
  - {execution: decentralised, message_delay: 5}
seeding: shared
checkpoints: checkpoints/no_layer
train_overrides: [env.safety=none, env.eval_safety=null]
