# One image for the router and all four services. Slim base, non-root user, runtime
# dependencies only (no test or optional extras).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /opt/odos
COPY pyproject.toml README.md ./
COPY schemas ./schemas
COPY odos ./odos
COPY services ./services
RUN pip install --no-cache-dir . && useradd --system --uid 10001 --no-create-home odos
USER odos
COPY --chown=odos deploy /etc/odos
ENV ODOS_PARAMS_FILE=/etc/odos/odos.toml
EXPOSE 7447
CMD ["odos", "router", "--config", "/etc/odos/router.json5"]
