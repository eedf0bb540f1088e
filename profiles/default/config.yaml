# Local runs (make run). Resources per rule are declared in the rules themselves.
cores: 2
rerun-incomplete: true
show-failed-logs: true
printshellcmds: true
