# Teacher traces from DeepSeek-R1 (set DEEPSEEK_API_KEY), 5,000 states as in the paper.
# trace_style brief: R1 answers with the one-line `brief` check (about 47 Qwen2.5 tokens a decision, README: The
# paper's setting) and its own long chain of thought is dropped; trace_style model keeps it (the paper's traces,
# hundreds of tokens: seconds per decision).
# For the built-in rule teacher instead: teacher: rule, reasoning_style: brief (words: about 95 tokens).
states: runs/qwen2.5-1.5b/states
out: runs/qwen2.5-1.5b/traces
n: 5000
teacher: api
base_url: https://api.deepseek.com
model: deepseek-reasoner
api_key_env: DEEPSEEK_API_KEY
max_concurrency: 16
cache: runs/qwen2.5-1.5b/teacher_cache.jsonl
trace_style: brief
reasoning_style: brief
