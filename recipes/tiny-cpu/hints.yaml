# Stage 6: rule-teacher Wait... hints, leak check, STaR filter (re-ask the action agent with the hint).
profile: runs/tiny-cpu/profile
action_model: runs/tiny-cpu/grpo
out: runs/tiny-cpu/hints
teacher: rule
star_filter: true
target: 5000
batch_size: 500
