# snakemake --profile profiles/local
printshellcmds: true
show-failed-logs: true
rerun-incomplete: true
keep-going: false
