# AssistLab server image. Checked by reading only: no Docker engine runs where it was written
# (see README, "Deploy"). Python 3.11 slim; the lock file pins every dependency.
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 \
    ASSISTLAB_DATA_DIR=/var/lib/assistlab NUMBA_CACHE_DIR=/var/lib/assistlab/numba-cache
WORKDIR /srv/assistlab
COPY requirements.lock ./
RUN pip install --no-cache-dir -r requirements.lock
COPY pyproject.toml README.md ./
COPY app ./app
COPY sim_backend ./sim_backend
COPY migrations ./migrations
COPY templates ./templates
COPY static ./static
RUN pip install --no-cache-dir --no-deps . \
    && useradd --system --home /var/lib/assistlab assistlab \
    && mkdir -p /var/lib/assistlab && chown assistlab /var/lib/assistlab
USER assistlab
EXPOSE 8000
# Migrations run on start; they are idempotent.
CMD ["sh", "-c", "assistlab migrate && exec assistlab serve --host 0.0.0.0 --port 8000 --workers ${ASSISTLAB_WORKERS:-2}"]
