# Teacher traces from DeepSeek-R1 (set DEEPSEEK_API_KEY), 5,000 states as in the paper.
# For the built-in rule teacher instead: teacher: rule, reasoning_style: words.
states: runs/qwen2.5-1.5b/states
out: runs/qwen2.5-1.5b/traces
n: 5000
teacher: api
base_url: https://api.deepseek.com
model: deepseek-reasoner
api_key_env: DEEPSEEK_API_KEY
max_concurrency: 16
cache: runs/qwen2.5-1.5b/teacher_cache.jsonl
