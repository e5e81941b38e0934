# Evaluation image: the submission and the local scorer, with only the evaluation dependencies (no torch, no Ray).
# Everything the scoring needs, including grid2op's bundled test scenarios, is inside the image: nothing is
# downloaded when it runs.
#
#   docker build -t sas-eval .
#   docker run --rm sas-eval                                   # default: 2 track-1 scenarios, result in /app/result.json
#   docker run --rm sas-eval python evaluate.py --env l2rpn_case14_sandbox --seeds 0-9   # any other scoring run
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg

WORKDIR /app

# Dependencies first, so that editing the code does not reinstall them.
COPY requirements-eval.txt .
RUN pip install --no-cache-dir -r requirements-eval.txt \
    && python -c "import grid2op, lightsim2grid; print('grid2op', grid2op.__version__, 'lightsim2grid', lightsim2grid.__version__)"

COPY . .

CMD ["python", "evaluate.py", "--env", "l2rpn_neurips_2020_track1", "--seeds", "0-1", "--json", "/app/result.json"]
