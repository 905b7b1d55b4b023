# skind in a container: the package in a venv, the configuration in /etc/skind.
# Real-time needs: docker run --cap-add sys_nice --cap-add ipc_lock --ulimit rtprio=99 \
#   --ulimit memlock=-1 --network host skind
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 VIRTUAL_ENV=/opt/skind
RUN python -m venv /opt/skind
ENV PATH=/opt/skind/bin:$PATH

WORKDIR /src
COPY pyproject.toml README.md ./
COPY skind ./skind
COPY hal ./hal
COPY drivers ./drivers
RUN pip install --no-cache-dir '.[franka]'

COPY config /etc/skind
RUN cp /etc/skind/sim.toml /etc/skind/skind.toml && useradd --system --no-create-home skind
USER skind
EXPOSE 7447
ENTRYPOINT ["skind"]
CMD ["run", "--config", "/etc/skind/skind.toml"]
