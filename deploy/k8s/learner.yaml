# The learner: one replica with a persistent volume for its run folder (checkpoints, best/,
# metrics.csv survive a restart; it resumes with --resume), TLS and the run token from the
# Secret `maca-secrets` (see README.md here), readiness from `maca status` over TLS.
apiVersion: v1
kind: Service
metadata:
  name: learner
  labels: {app: maca-learner}
spec:
  selector: {app: maca-learner}
  ports:
    - name: grpc
      port: 50051
      targetPort: 50051
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: maca-learner
  labels: {app: maca-learner}
spec:
  serviceName: learner
  replicas: 1
  selector:
    matchLabels: {app: maca-learner}
  template:
    metadata:
      labels: {app: maca-learner}
    spec:
      terminationGracePeriodSeconds: 120
      containers:
        - name: learner
          image: maca-swarm:local
          imagePullPolicy: IfNotPresent
          command: ["learner", "--resume-if-any"]
          env:
            - {name: MACA_LISTEN, value: "0.0.0.0:50051"}
            - {name: MACA_SCENARIO, value: "3u1o"}
            - {name: MACA_ALGO, value: "maca"}
            - {name: MACA_OUT, value: "/runs/k8s"}
            - {name: MACA_TIME_LIMIT, value: "1h"}
            - {name: MACA_TOKEN_FILE, value: /run/secrets/maca_token}
            - {name: MACA_TLS_CERT, value: /run/secrets/maca_learner_cert}
            - {name: MACA_TLS_KEY, value: /run/secrets/maca_learner_key}
            - {name: RUST_LOG, value: info}
          ports:
            - {name: grpc, containerPort: 50051}
          readinessProbe:
            exec:
              command: ["maca", "status", "--learner", "https://127.0.0.1:50051",
                        "--tls-ca", "/run/secrets/maca_ca",
                        "--token-file", "/run/secrets/maca_token"]
            periodSeconds: 5
            timeoutSeconds: 5
          resources:
            # The replay ring (default 1M transitions) fills to ~0.95 GB for 3U1O and ~1.25 GB
            # for 4U2O; the learner refuses a ring larger than 3/4 of this limit at start.
            requests: {cpu: "1", memory: 1Gi}
            limits: {memory: 4Gi}
          volumeMounts:
            - {name: runs, mountPath: /runs}
            - {name: secrets, mountPath: /run/secrets, readOnly: true}
      volumes:
        - name: secrets
          secret:
            secretName: maca-secrets
            items:
              - {key: token, path: maca_token}
              - {key: ca.pem, path: maca_ca}
              - {key: learner.pem, path: maca_learner_cert}
              - {key: learner.key, path: maca_learner_key}
  volumeClaimTemplates:
    - metadata:
        name: runs
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 2Gi}
