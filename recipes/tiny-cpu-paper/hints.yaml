# Stage 6: rule-teacher Wait... hints, leak check, STaR filter (re-ask the action agent with the hint).
profile: runs/tiny-cpu-paper/profile
action_model: runs/tiny-cpu-paper/refresh
out: runs/tiny-cpu-paper/hints
teacher: rule
star_filter: true
target: 5000
batch_size: 500
