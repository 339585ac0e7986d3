#!/usr/bin/env bash
# The workflow on a real SLURM: a single-node cluster on this machine (docs/cluster.md
# "Testing against a real SLURM"). As root, from anywhere, in a few minutes:
#
#     bash tests/cluster/run.sh
#
# 1. installs Debian's SLURM, munge, slurmdbd and MariaDB if missing and starts a private
#    single-node cluster with accounting (tests/cluster/slurm.sh; state under a temp folder);
# 2. runs a small config (two short takes of resources/cmu, three chunks; kinfit 20 and physfit
#    10 iterations; no synthesis, renders or exports) locally, and the same config through
#    `--profile profiles/slurm`, in their own folders (--directory), and checks that every
#    artifact is equal (tests/cluster/compare_results.py);
# 3. runs it through SLURM once more, scancels the job that runs a physics fit while it runs,
#    lets Snakemake stop, re-runs the same command, and checks that the re-run finished the
#    workflow, re-ran only the cancelled job's stages, left every earlier artifact untouched
#    (mtimes) and no partial or temporary file, and that the results equal the local run's;
# 4. stops every daemon it started (also on failure) and removes the temp folder on success.
#
# Environment: PYTHON (the interpreter with physmotion and the pins, default: the repo's .venv,
# else python3), KEEP=1 keeps the temp folder, SLURM_TEST_PORT_BASE (default 16817),
# STEP_TIMEOUT (seconds per Snakemake run, default 1200).
set -euo pipefail
export LC_ALL=C   # sort and join agree on the order

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
HERE=$REPO/tests/cluster
if [[ -z ${PYTHON:-} ]]; then
    if [[ -x $REPO/.venv/bin/python ]]; then PYTHON=$REPO/.venv/bin/python; else PYTHON=$(command -v python3); fi
fi
# every Snakemake run is bounded (a plugin waiting for a job state that never comes fails the
# test instead of hanging it)
SNAKEMAKE=(timeout -k 30 "${STEP_TIMEOUT:-1200}" "$PYTHON" -m snakemake -s "$REPO/Snakefile")
((EUID == 0)) || { echo "tests/cluster/run.sh: run as root (it installs and starts SLURM)" >&2; exit 2; }
"$PYTHON" -c "import physmotion, snakemake_executor_plugin_slurm" 2>/dev/null || {
    echo "tests/cluster/run.sh: $PYTHON lacks physmotion or the SLURM executor plugin" \
        "(pip install -r envs/requirements.txt && pip install -e .)" >&2
    exit 2
}

# shellcheck source=tests/cluster/slurm.sh
source "$HERE/slurm.sh"

WORK=$(mktemp -d /tmp/physmotion-cluster.XXXXXX)
chmod 755 "$WORK"   # munged and MariaDB run as their own users below it
OK=0
RUN1_PID=""
cleanup() {
    local rc=$?
    # a Snakemake run of ours still going (a failed step), its jobs, then the daemons
    if [[ -n ${RUN1_PID:-} ]] && kill -0 "$RUN1_PID" 2>/dev/null; then
        kill -TERM "$RUN1_PID" 2>/dev/null || true
        wait "$RUN1_PID" 2>/dev/null || true
    fi
    if [[ -n ${SLURM_CONF:-} ]] && command -v scancel >/dev/null; then
        scancel --user="$(id -un)" >/dev/null 2>&1 || true
    fi
    slurm_down
    if ((OK)) && [[ -z ${KEEP:-} ]]; then
        rm -rf "$WORK"
    else
        _log "kept $WORK (logs: $WORK/*.log, SLURM: $WORK/slurm/log)"
    fi
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

T0=$SECONDS
slurm_up "$WORK/slurm"
export PHYSMOTION_SLURM_ACCOUNT=$SLURM_TEST_ACCOUNT     # the profile's placeholders
export PHYSMOTION_SLURM_PARTITION=$SLURM_TEST_PARTITION

# The small config: like tests/test_workflow.py's tiny run, without synthesis.
"$PYTHON" - "$WORK" "$REPO" <<'EOF'
import sys
from pathlib import Path

import yaml

work, repo = Path(sys.argv[1]), Path(sys.argv[2])
sheet = work / "samples.tsv"
sheet.write_text(
    "subject\tsequence\taction\tfile\tsplit\tskeleton\n"
    "s16\t16_35\trunning\tdaz_retarget_24fps/16_35.bvh.gz\ttrain\tdaz\n"
    "s02\t02_01\twalking\tdaz_retarget_24fps/02_01.bvh.gz\tval\tdaz\n"
)
cfg = {
    "results": "results",
    "chunk_frames": 80,
    "datasets": {
        "cmu": {"enabled": False},
        "tiny": {
            "format": "bvh",
            "root": str(repo / "resources/cmu"),
            "sheet": str(sheet),
            "skeletons": {
                "daz": {"joint_map": "daz", "length_unit_m": 0.01, "drop_first_frame": True}
            },
        },
    },
    "shape_space": {"datasets": ["tiny"]},
    "pose_prior": {"datasets": ["tiny"]},
    "kinfit": {"iterations": 20, "progress": False},
    "physfit": {"iterations": 10, "force_warmup_iterations": 5, "progress": False},
    "synthesis": {"enabled": False},
    "render": {"enabled": False},
    "export": {"enabled": False},
}
(work / "small.yaml").write_text(yaml.safe_dump(cfg))
EOF
CONFIG=(--configfile "$WORK/small.yaml")
# Status checks every few seconds (the plugin's default waits 40 s before the first one).
FAST=(--slurm-init-seconds-before-status-checks 2 --seconds-between-status-checks 2)

cd "$REPO"
_log "local run (--cores 2, 1 thread per job)"
t=$SECONDS
nice -n 10 "${SNAKEMAKE[@]}" --directory "$WORK/local" "${CONFIG[@]}" --cores 2 \
    >"$WORK/local.log" 2>&1 || { tail -n 40 "$WORK/local.log"; exit 1; }
LOCAL_S=$((SECONDS - t))

_log "SLURM run (--profile profiles/slurm)"
t=$SECONDS
nice -n 10 "${SNAKEMAKE[@]}" --directory "$WORK/cluster" "${CONFIG[@]}" --profile profiles/slurm \
    "${FAST[@]}" >"$WORK/cluster.log" 2>&1 || { tail -n 60 "$WORK/cluster.log"; exit 1; }
CLUSTER_S=$((SECONDS - t))
"$PYTHON" "$HERE/compare_results.py" "$WORK/local/results" "$WORK/cluster/results" \
    || { _log "SLURM results differ from the local run's"; exit 1; }
SUBMITTED=$(grep -c "submitted with SLURM jobid" "$WORK/cluster.log" || true)
_log "SLURM jobs of that run (sacct: id|comment = rule or group|state|CPUs|memory|time limit|elapsed):"
sacct -X -n -P -S "now-1hours" -o JobID,Comment%60,State,AllocCPUS,ReqMem,Timelimit,Elapsed \
    | sed 's/^/    /' >&2

# --- a cancelled job and the re-run of the same command -------------------------------
RUN=("${SNAKEMAKE[@]}" --directory "$WORK/cancel" "${CONFIG[@]}" --profile profiles/slurm
    "${FAST[@]}" --restart-times 0)   # no automatic resubmission: the re-run must finish it
_log "SLURM run to cancel: waiting for a physics fit to run"
nice -n 10 "${RUN[@]}" >"$WORK/cancel1.log" 2>&1 &
RUN1_PID=$!
VICTIM="" CHUNK=""
for _ in $(seq 1800); do   # 0.2 s steps: up to 6 minutes
    # running group jobs with the physics fit (comment rule_physfit_<its rules>; not the
    # ablation's rule_physfit_no_dynamics_...)
    for job in $(squeue -h -t RUNNING -o "%i %200k" \
        | awk '$2 ~ /^rule_physfit_/ && $2 !~ /^rule_physfit_no_dynamics/ {print $1}'); do
        # its chunk, from the job's own log (the job step lists its jobs as it starts them)
        slog=$(find "$WORK/cancel/.snakemake/slurm_logs" -name "$job.log" 2>/dev/null | head -n 1)
        out=$(grep -o 'results/[^ ,]*/physfit\.h5' "$slog" 2>/dev/null | head -n 1) || true
        [[ -n $out ]] || continue
        CHUNK=$(dirname "${out#results/}")
        # its physics fit runs: the script has opened its log, the artifact is not written yet
        if [[ -e $WORK/cancel/results/logs/$CHUNK/physfit.log && ! -e $WORK/cancel/$out ]]; then
            scancel "$job"
            VICTIM=$job
            break 2
        fi
    done
    kill -0 "$RUN1_PID" 2>/dev/null || break
    sleep 0.2
done
[[ -n $VICTIM ]] || { _log "no running physics fit seen to cancel"; tail -n 40 "$WORK/cancel1.log"; exit 1; }
_log "scancel $VICTIM (physfit of $CHUNK running)"
sleep 1
_log "its physfit.log then: $(tail -n 1 "$WORK/cancel/results/logs/$CHUNK/physfit.log" | cut -c1-150)"
RC1=0
wait "$RUN1_PID" || RC1=$?
STATE=$(sacct -X -n -P -j "$VICTIM" -o State | head -n 1)
_log "first run exited with $RC1; job $VICTIM: $STATE"
((RC1 != 0)) || { _log "the run with a cancelled job should have failed"; exit 1; }
[[ $STATE == CANCELLED* ]] || { _log "job $VICTIM is $STATE, not CANCELLED"; exit 1; }
[[ ! -e $WORK/cancel/results/$CHUNK/physfit.h5 ]] || { _log "partial physfit.h5 kept"; exit 1; }

# every file the first run left (artifacts, plots, tables), with its mtime in ns
snapshot() {
    (cd "$WORK/cancel/results" && find . -type f ! -path './logs/*' ! -path './benchmarks/*' \
        -printf '%p %T@\n' | sort)
}
snapshot >"$WORK/before.txt"
STRAY=$(find "$WORK/cancel/results" -name '.*.tmp' | wc -l)
((STRAY == 0)) || { _log "stray temporary files after the cancel"; exit 1; }

_log "re-run of the same command"
nice -n 10 "${RUN[@]}" >"$WORK/cancel2.log" 2>&1 || { tail -n 60 "$WORK/cancel2.log"; exit 1; }
snapshot >"$WORK/after.txt"
CHANGED=$(join -j 1 "$WORK/before.txt" "$WORK/after.txt" | awk '$2 != $3' | wc -l)
KEPT=$(wc -l <"$WORK/before.txt")
((CHANGED == 0)) || { _log "the re-run rewrote $CHANGED finished artifacts"; exit 1; }
MISSING=$(join -v 1 -j 1 "$WORK/before.txt" "$WORK/after.txt" | wc -l)
((MISSING == 0)) || { _log "$MISSING artifacts vanished in the re-run"; exit 1; }
# the re-run's jobs (its Job stats): the cancelled group job's stages and the tables only
RERUN_JOBS=$(sed -n '/^Job stats:/,/^total/p' "$WORK/cancel2.log" \
    | awk 'NF == 2 && $2 ~ /^[0-9]+$/ && $1 != "total" {print $1 "=" $2}' | sort -u | paste -sd' ')
for entry in $RERUN_JOBS; do
    case ${entry%%=*} in
        physfit | evaluate | plots | render | export | estimation_tables | report_tables | all) ;;
        *) _log "the re-run ran ${entry%%=*} again (jobs: $RERUN_JOBS)"; exit 1 ;;
    esac
done
[[ " $RERUN_JOBS " == *" physfit=1 "* ]] || { _log "the re-run did not redo one physics fit: $RERUN_JOBS"; exit 1; }
RERUN_SUBMITTED=$(grep -c "submitted with SLURM jobid" "$WORK/cancel2.log" || true)
STRAY=$(find "$WORK/cancel/results" -name '.*.tmp' | wc -l)
((STRAY == 0)) || { _log "stray temporary files after the re-run"; exit 1; }
"$PYTHON" "$HERE/compare_results.py" "$WORK/local/results" "$WORK/cancel/results" \
    || { _log "the cancelled and re-run results differ from the local run's"; exit 1; }
[[ $("${SNAKEMAKE[@]}" --directory "$WORK/cancel" "${CONFIG[@]}" -n 2>&1) == *"Nothing to be done"* ]] \
    || { _log "a third run still has jobs to do"; exit 1; }

OK=1
cat >&2 <<EOF
[cluster] PASSED in $((SECONDS - T0)) s ($(sinfo -V), node $(hostname -s), $(nproc) CPUs)
  small config: local run $LOCAL_S s (--cores 2); SLURM run $CLUSTER_S s, $SUBMITTED SLURM jobs;
  artifacts equal (tests/cluster/compare_results.py, tolerance 1e-6).
  cancel: job $VICTIM scancelled while the physics fit of $CHUNK ran -> $STATE; first run exit $RC1;
  no physfit.h5 and no temporary file kept. The re-run ($RERUN_SUBMITTED SLURM job; $RERUN_JOBS)
  left all $KEPT earlier files untouched (mtimes), finished the workflow, equal to the local
  run; a third run has nothing to do.
EOF
