# Local defaults: `snakemake --workflow-profile workflow/profiles/default` (the make targets pass it).
cores: 2
printshellcmds: true
rerun-incomplete: true
keep-going: true
show-failed-logs: true
