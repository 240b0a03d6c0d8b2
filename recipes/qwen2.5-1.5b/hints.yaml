# Stage 6: rule-teacher Wait... hints, leak check, STaR filter (re-ask the action agent with the hint).
profile: runs/qwen2.5-1.5b/profile
action_model: runs/qwen2.5-1.5b/grpo
out: runs/qwen2.5-1.5b/hints
teacher: rule
star_filter: true
target: 5000
batch_size: 256
max_new_tokens: 512
prompt_style: full
