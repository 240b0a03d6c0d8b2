# The paper's thermal controller: one zone's temperature T held in a band around a setpoint, with
# safety limits outside it and a latch that keeps heating or cooling going inside the band.
name: thermal
description: >-
  You are the action agent of a closed-loop thermal controller. Each step you read the zone
  temperature T and choose the heating/cooling power as a multiple of the unit {unit}.

# What the agent reads each step. The declared range is what a trained agent is meant to follow.
readings:
  T: {unit: degC, range: [-100, 250], decimals: 1, text: zone temperature}

# What a user sets (the requirement spec), and the thresholds the prompt shows, derived from it.
params:
  T_set: {unit: degC, range: [-30, 120], text: setpoint}
  band: {unit: degC, range: [0.5, 5], text: half-width of the target band}
  safety_margin: {unit: degC, range: [0.6, 15], text: distance from T_set to the safety limits}
constraints:
  - safety_margin > band
thresholds:
  T_low: {value: T_set - band, short: lo}
  T_high: {value: T_set + band, short: hi}
  T_safe_low: {value: T_set - safety_margin, short: slo}
  T_safe_high: {value: T_set + safety_margin, short: shi}

# The answer vocabulary: multiples of the power unit, whose symbol a prompt may rename (protocol iii).
unit: Q
actions:
  cool2: {text: "-2{unit}", value: -2, drive: {power: -2}}
  cool: {text: "-{unit}", value: -1, drive: {power: -1}}
  idle: {text: "0", value: 0, drive: {power: 0}}
  heat: {text: "+{unit}", value: 1, drive: {power: 1}}
  heat2: {text: "+2{unit}", value: 2, drive: {power: 2}}
start: idle

# Priority order: the first rule whose condition holds decides.
rules:
  - name: safety_high
    when: T >= T_safe_high
    then: cool2
    says: if T >= T_safe_high
    hints:
      - Wait... compare T with the upper safety limit shi again, digit by digit.
      - Wait... is T at or above T_safe_high? Check that limit before any band rule.
  - name: safety_low
    when: T <= T_safe_low
    then: heat2
    says: if T <= T_safe_low
    hints:
      - Wait... compare T with the lower safety limit slo again, digit by digit.
      - Wait... is T at or below T_safe_low? The safety rules come first.
  - name: upper_band
    when: T > T_high
    then: cool
    says: if T > T_high
    hints:
      - Wait... T is below shi but look again at T against hi.
      - Wait... re-check T against the upper band edge T_high.
  - name: lower_band
    when: T < T_low
    then: heat
    says: if T < T_low
    hints:
      - Wait... T is above slo but look again at T against lo.
      - Wait... re-check T against the lower band edge T_low.
  - name: latch_heat
    when: prev > 0
    then: heat
    says: if T_low <= T <= T_high and the previous action was positive
    hints:
      - Wait... T is inside the band; the previous action was heating, and the latch keeps it.
      - Wait... no band edge is crossed, so look at the sign of the previous action.
  - name: latch_cool
    when: prev < 0
    then: cool
    says: if T_low <= T <= T_high and the previous action was negative
    hints:
      - Wait... T is inside the band; the previous action was cooling, and the latch keeps it.
      - Wait... no band edge is crossed, so look at the sign of the previous action.
  - name: default
    then: idle
    says: otherwise
    hints:
      - Wait... T is inside the band and nothing was running before; which rule is left?
      - Wait... no edge is crossed and the previous action did not heat or cool.

# GRPO's reward per answer: correct, or the first worse case that matches a wrong answer, else other.
rewards:
  correct: 1.0
  invalid: -1.0
  other: 0.0
  worse:
    - {name: latch_early_exit, score: -0.5, rule: [latch_heat, latch_cool], answer: [idle]}
    - {name: polarity_inversion, score: -0.75, opposite: true}

# The rule teacher's line for the rules over the previous action alone (after every threshold check failed).
reasoning:
  prev_line: "band prev {prev} {rule}"
  brief_prev_line: "in band, previous {prev} -> {rule}"

# The simulated plant: rulealign.plants.thermal's first-order zones, driven by `power` in units of Q.
plant:
  kind: thermal
