# A department install: AssistLab on PostgreSQL. Set ASSISTLAB_SECRET_KEY and
# POSTGRES_PASSWORD in a .env file beside this one before `docker compose up -d`.
# Power analyses run on the Dask scheduler and workers below (same image, so the same
# code and versions): `docker compose up -d --scale dask-worker=N`, one worker process
# (one core) per container.
services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_DB: assistlab
      POSTGRES_USER: assistlab
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U assistlab -d assistlab"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  app:
    build: .
    depends_on:
      postgres:
        condition: service_healthy
    environment:
      ASSISTLAB_ENVIRONMENT: production
      ASSISTLAB_DATABASE_URL: postgresql+psycopg://assistlab:${POSTGRES_PASSWORD}@postgres:5432/assistlab
      ASSISTLAB_SECRET_KEY: ${ASSISTLAB_SECRET_KEY:?set ASSISTLAB_SECRET_KEY in .env (48+ random characters)}
      ASSISTLAB_WORKERS: "2"
      ASSISTLAB_DASK_SCHEDULER: tcp://dask-scheduler:8786
    ports:
      - "8000:8000"
    volumes:
      - appdata:/var/lib/assistlab
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"]
      interval: 10s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  dask-scheduler:
    build: .
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--no-dashboard"]
    expose:
      - "8786"
    restart: unless-stopped

  dask-worker:
    build: .
    depends_on:
      - dask-scheduler
    # one process, one thread: a study's simulation runs on one core
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nworkers", "1", "--nthreads", "1", "--no-dashboard"]
    restart: unless-stopped

volumes:
  pgdata:
  appdata:
