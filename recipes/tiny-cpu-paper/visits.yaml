# The states protocol (i) reads and the GRPO agent's own verified answers on them (rulealign.stages.visits). With the
# rules validator only the expert's action is ever executed, so protocol (i)'s trajectories are the expert's: its
# closed loop on paper and feasible scenarios of a stream no evaluation draws, 30 x 500 steps of each (as protocol
# (i)). A saturated loop reads one state for a hundred steps, so rows are drawn over the steps, not the states.
model: runs/tiny-cpu-paper/grpo
out: runs/tiny-cpu-paper/visits
seed: 7
scenario_kinds: [paper, feasible]
episodes: 30
steps: 500
# a state the agent answers off the rules' trace gets 8 sampled tries; the first on the trace is its row
samples: 8
temperature: 1.0
# rows the hint refresh trains on beside its 5,000 teacher rows (no teacher call: the agent's own answers, verified)
rows: 1000
batch_size: 512
