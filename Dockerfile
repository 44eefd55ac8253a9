# One image for the API and the workers; docker-compose.yml picks the command.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app

# CPU-only torch from its own index, pinned as in pyproject.toml (compose's gpu profile builds with
# CUDA's index instead); its own dependencies are pinned in the lock with everything else.
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
RUN pip install --no-deps --index-url ${TORCH_INDEX} torch==2.13.0

# Every other runtime dependency at the exact version and file hashes of requirements.lock
# (scripts/lock.py; tests/test_deploy.py holds it to pyproject.toml's ranges), so a rebuild months
# later gets the same bytes or fails.
COPY requirements.lock ./
RUN pip install --require-hashes --no-deps -r requirements.lock

COPY pyproject.toml README.md ./
COPY schemas schemas
COPY clients clients
COPY core core
COPY cli cli
COPY service service
COPY workers workers
COPY engine engine
COPY media media
# The project alone, then `pip check`: a lock that misses a dependency fails the build here.
RUN pip install --no-deps . && pip check
# The shipped models: trajectory predictors and forest policies (read by the registry, predictors, workers).
COPY models /app/models
ENV INTERPLAY_MODELS_DIR=/app/models
# Real trajectory datasets (eth_ucy/, fqa_ethucy/, ...; ../shared/data in a checkout) are mounted here;
# the generated ones (charges, collisions) need none.
ENV INTERPLAY_DATA_ROOT=/app/data

RUN useradd --create-home interplay
USER interplay
EXPOSE 8000
# The CMD listens on every interface: the API checks at start that it has INTERPLAY_API_KEYS
# (or INTERPLAY_ALLOW_OPEN=1), and needs to know the host to do so.
ENV INTERPLAY_HOST=0.0.0.0
CMD ["uvicorn", "service.app:app", "--host", "0.0.0.0", "--port", "8000"]
