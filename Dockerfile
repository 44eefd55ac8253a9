# One image for the API and the workers; docker-compose.yml picks the command.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app

# CPU-only torch from its own index, pinned as in pyproject.toml.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0

COPY pyproject.toml README.md ./
COPY schemas schemas
COPY clients clients
COPY core core
COPY cli cli
COPY service service
COPY workers workers
COPY engine engine
COPY forests forests
RUN pip install '.[server,engine]'
# The shipped models: trajectory predictors and forest policies (read by the registry, predictors, workers).
COPY models /app/models
ENV INTERPLAY_MODELS_DIR=/app/models

RUN useradd --create-home interplay
USER interplay
EXPOSE 8000
CMD ["uvicorn", "service.app:app", "--host", "0.0.0.0", "--port", "8000"]
