# A greenhouse: air temperature T and relative humidity H, held by a heater, roof vents and a mister. The rules
# combine both readings (a hot and dry house is vented and misted; a cold and humid one heated and vented) and
# keep the heater on until T reaches the setpoint once it was needed.
name: greenhouse
description: >-
  You are the action agent of a greenhouse climate controller. Each step you read the air temperature T and the
  relative humidity H and choose what the heater, the roof vents and the mister do.

readings:
  T: {unit: degC, range: [-10, 50], decimals: 1, text: air temperature}
  H: {unit: "%", range: [0, 100], decimals: 1, text: relative humidity}

params:
  T_set: {unit: degC, range: [12, 32], text: temperature setpoint}
  T_band: {unit: degC, range: [0.5, 4], text: half-width of the temperature band}
  frost_gap: {unit: degC, range: [2, 10], text: distance from the band's bottom to the frost limit}
  H_low: {unit: "%", range: [30, 60], text: lowest humidity allowed}
  H_high: {unit: "%", range: [65, 95], text: highest humidity allowed}
thresholds:
  T_frost: {value: T_set - T_band - frost_gap, short: frost}
  T_low: {value: T_set - T_band, short: lo}
  T_mid: {value: T_set, short: mid}
  T_high: {value: T_set + T_band, short: hi}
  H_min: {value: H_low, short: hmin}
  H_max: {value: H_high, short: hmax}

# seven actions over three actuators
actions:
  idle: {text: IDLE, value: 0, drive: {heater: 0, vent: 0, mister: 0}}
  heat: {text: HEAT, value: 1, drive: {heater: 1, vent: 0, mister: 0}}
  vent: {text: VENT, value: 2, drive: {heater: 0, vent: 1, mister: 0}}
  mist: {text: MIST, value: 3, drive: {heater: 0, vent: 0, mister: 1}}
  heat_vent: {text: HEAT+VENT, value: 4, drive: {heater: 1, vent: 1, mister: 0}}
  heat_mist: {text: HEAT+MIST, value: 5, drive: {heater: 1, vent: 0, mister: 1}}
  vent_mist: {text: VENT+MIST, value: 6, drive: {heater: 0, vent: 1, mister: 1}}
start: idle

rules:
  - name: frost
    when: T <= T_frost
    then: heat
    hints: ["Wait... compare T with the frost limit again, digit by digit; frost protection comes first."]
  - name: hot_dry
    when: T > T_high and H <= H_min
    then: vent_mist
    hints: ["Wait... T is above the band and H is at or below its minimum; check both again."]
  - name: hot
    when: T > T_high
    then: vent
    hints: ["Wait... check T against the band's top edge hi again."]
  - name: cold_humid
    when: T < T_low and H >= H_max
    then: heat_vent
    hints: ["Wait... T is below the band and H is at or above its maximum; check both again."]
  - name: cold_dry
    when: T < T_low and H <= H_min
    then: heat_mist
    hints: ["Wait... T is below the band and H is at or below its minimum; check both again."]
  - name: cold
    when: T < T_low
    then: heat
    hints: ["Wait... check T against the band's bottom edge lo again."]
  - name: humid
    when: H >= H_max
    then: vent
    hints: ["Wait... T is in its band; check H against its maximum again."]
  - name: dry
    when: H <= H_min
    then: mist
    hints: ["Wait... T is in its band; check H against its minimum again."]
  - name: warm_up
    when: prev in [heat, heat_vent, heat_mist] and T < T_mid
    then: heat
    says: if the previous action heated and T < T_mid (the heater stays on until T reaches the setpoint)
    hints: ["Wait... the heater was on; it stays on until T reaches mid."]
  - name: rest
    then: idle
    hints: ["Wait... T and H are both inside their bands; which rule is left?"]

# hot_dry and hot both test `T > T_high`, cold_humid, cold_dry and cold `T < T_low`: a failing test is written once;
# H's digit pairs run over four digits (10.0 is `0100`, 100.0 `1000`), as the prompt shows them
reasoning:
  skip_repeated: true
  full_width_pairs: true

rewards:
  correct: 1.0
  invalid: -1.0
  other: 0.0
  worse:
    - {name: frost_missed, score: -1.0, rule: [frost]}
    - {name: heat_when_hot, score: -0.75, rule: [hot_dry, hot], answer: [heat, heat_vent, heat_mist]}
    - {name: vent_when_cold, score: -0.75, rule: [frost, cold, cold_dry], answer: [vent, vent_mist]}

# the house: T relaxes toward the outside air, the heater adds 0.8 degC a step and the vents take 0.6; H relaxes
# toward the outside air's humidity, the mister adds 3 %, the vents take 2 % and the heater dries by 0.5 %
plant:
  steps: 300
  readings:
    T:
      start: [0, 40]
      ambient: [-5, 35]
      leak: 0.04
      drive: {heater: 0.8, vent: -0.6}
      noise: 0.05
    H:
      start: [20, 95]
      ambient: [30, 95]
      leak: 0.03
      drive: {mister: 3.0, vent: -2.0, heater: -0.5}
      noise: 0.3
  in_range: T >= T_low and T <= T_high and H >= H_min and H <= H_max
