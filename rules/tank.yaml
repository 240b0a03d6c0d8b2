# A storage tank's level L held in a band by a feed pump with three speeds, against a varying outflow. Its
# actions are asymmetric (three fill speeds, one way to lower the level), and an overflow alarm, once raised,
# is held, with the pump off and the relief valve open, until the level has fallen below a reset level.
name: tank
description: >-
  You are the action agent of a tank level controller. Each step you read the level L (percent of the tank's
  height) and choose the feed pump's speed, or raise the overflow alarm.

readings:
  L: {unit: "%", range: [0, 100], decimals: 1, text: tank level}

params:
  L_set: {unit: "%", range: [25, 70], text: level setpoint}
  band: {unit: "%", range: [1, 6], text: half-width of the level band}
  alarm_gap: {unit: "%", range: [4, 20], text: distance from the band's top to the overflow alarm}
  reset_drop: {unit: "%", range: [1, 12], text: how far below the alarm level the alarm resets}
  dry_gap: {unit: "%", range: [4, 20], text: distance from the band's bottom to the dry-run limit}
constraints:
  - reset_drop < alarm_gap
thresholds:
  L_low: {value: L_set - band, short: lo}
  L_high: {value: L_set + band, short: hi}
  L_alarm: {value: L_set + band + alarm_gap, short: alarm}
  L_reset: {value: L_set + band + alarm_gap - reset_drop, short: reset}
  L_dry: {value: L_set - band - dry_gap, short: dry}

# pump speeds fill the tank; only the alarm (pump off, relief valve open) lowers it faster than the outflow
actions:
  alarm: {text: ALARM, value: -1, drive: {pump: 0, valve: 1}}
  stop: {text: STOP, value: 0, drive: {pump: 0, valve: 0}}
  fill1: {text: P1, value: 1, drive: {pump: 1, valve: 0}}
  fill2: {text: P2, value: 2, drive: {pump: 2, valve: 0}}
  fill3: {text: P3, value: 3, drive: {pump: 3, valve: 0}}
start: stop

rules:
  - name: overflow
    when: L >= L_alarm
    then: alarm
    hints:
      - Wait... compare L with the alarm level again, digit by digit; the overflow check comes first.
  - name: alarm_held
    when: prev == alarm and L >= L_reset
    then: alarm
    says: if the previous action was ALARM and L >= L_reset (the alarm holds until L falls below L_reset)
    hints:
      - Wait... the alarm was raised; it stays until L is below the reset level.
  - name: dry_run
    when: L <= L_dry
    then: fill3
    hints:
      - Wait... compare L with the dry-run limit again; a nearly empty tank fills at full speed.
  - name: high
    when: L > L_high
    then: stop
    hints:
      - Wait... L is above the band's top edge; check hi again.
  - name: low
    when: L < L_low
    then: fill2
    hints:
      - Wait... L is below the band's bottom edge; check lo again.
  - name: keep_filling
    when: prev > 0
    then: fill1
    says: if the previous action filled (P1, P2 or P3)
    hints:
      - Wait... L is inside the band and the pump was running; it keeps running slowly.
  - name: rest
    then: stop
    hints:
      - Wait... L is inside the band and the pump was not running; which rule is left?

rewards:
  correct: 1.0
  invalid: -1.0
  other: 0.0
  worse:
    - {name: missed_alarm, score: -1.0, rule: [overflow, alarm_held]}
    - {name: false_alarm, score: -0.75, answer: [alarm]}
    - {name: dry_run_missed, score: -0.75, rule: [dry_run], answer: [stop]}

reasoning:
  prev_line: "band prev {prev} {rule}"
  brief_prev_line: "in band, previous {prev} -> {rule}"

# the tank: the pump adds 1.4 % a step per speed, the relief valve drains 5 %, the outflow draws 0.5-2.5 %
plant:
  steps: 300
  readings:
    L:
      start: [2, 98]
      drive: {pump: 1.4, valve: -5.0}
      disturbance: [-2.5, -0.5]
      noise: 0.15
  in_range: L >= L_low and L <= L_high
